"""Error types. Every user-facing input error is a ``BiclError`` (a ``ValueError``)."""


class BiclError(ValueError):
    """Bad user input: the CLI prints the message on one line and exits with code 2."""


class UnknownEnvError(BiclError):
    """An environment name that is not registered."""


class InvalidParamError(BiclError):
    """An environment or algorithm parameter outside its valid range."""


class TooLargeError(BiclError):
    """An exact computation whose size is beyond what we run."""
