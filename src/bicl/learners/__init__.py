"""Learners shared by Bi-CL and the baselines: the same machinery over different action codecs.

* :mod:`bicl.learners.ddpg` — independent deterministic actors + one centralised critic
  (MADDPG structure); Bi-CL's route upper level and the MADDPG baseline.
* :mod:`bicl.learners.qmix` — per-robot utilities over a masked discrete action set + monotonic
  mixer; Bi-CL's graph upper level and the QMIX baseline.
* :mod:`bicl.learners.imitation` — the local guard policies ``eta^i``.
"""
