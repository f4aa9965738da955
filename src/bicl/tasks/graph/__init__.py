"""The graph-traversal task: the environment (``env``), graph descriptions, files and the frozen
graphs (``spec``), the random generator (``gen``), drawings (``draw``) and the plain NumPy
reference (``reference``). The package re-exports the environment and its descriptions."""

from bicl.tasks.graph.env import (
    GraphEnv,
    GraphFormatError,
    GraphParams,
    GraphState,
    RelevantGuardsGraph,
)
from bicl.tasks.graph.spec import (
    CONFIGS,
    DENSITIES,
    GRAPH_DEFAULTS,
    GRAPH_REQUIRED,
    JSON_EXTRA_KEYS,
    N_FROZEN,
    dumps_graph,
    frozen_names,
    frozen_text,
    graph_to_dict,
    load_graph,
    make_graph,
    save_graph,
)

__all__ = [
    "CONFIGS",
    "DENSITIES",
    "GRAPH_DEFAULTS",
    "GRAPH_REQUIRED",
    "JSON_EXTRA_KEYS",
    "N_FROZEN",
    "GraphEnv",
    "GraphFormatError",
    "GraphParams",
    "GraphState",
    "RelevantGuardsGraph",
    "dumps_graph",
    "frozen_names",
    "frozen_text",
    "graph_to_dict",
    "load_graph",
    "make_graph",
    "save_graph",
]
