"""Adapters that let octoarm probe other simulators (issue 18).

Each is a module of its own, imported only when asked for, so that octoarm
imports without the simulators installed:

* :mod:`octoarm.adapters.pyelastica`: a planar Cosserat rod of PyElastica
  (extra ``elastica``), a :class:`~octoarm.stiffness.host.HostProbeable`;
* :mod:`octoarm.adapters.mujoco`: any planar MuJoCo model with hinge joints
  (extra ``mujoco``), a :class:`~octoarm.stiffness.host.HostProbeable`;
* :mod:`octoarm.adapters.mjx`: the same model through MJX, a JAX
  :class:`~octoarm.stiffness.interface.ProbeableModel` and
  :class:`~octoarm.stiffness.limits.MechanicalModel` (extra ``mjx``).
"""
