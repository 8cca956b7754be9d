"""The paper's studies as library code: one :class:`~octoarm.experiments.common.AbstractStudy`
each, run by :func:`~octoarm.experiments.common.run_study` (registry:
:mod:`octoarm.experiments.registry`)."""
