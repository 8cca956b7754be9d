"""Adapters that let octoarm probe other simulators (issue 18).

Each is a module of its own that imports its simulator on first use, so
that every module of octoarm imports without the simulators installed (a
use without them raises an ImportError naming the extra):

* :mod:`octoarm.adapters.pyelastica`: a planar Cosserat rod of PyElastica
  (extra ``elastica``), a :class:`~octoarm.stiffness.host.HostProbeable`;
* :mod:`octoarm.adapters.mujoco`: any planar MuJoCo model with hinge joints
  (extra ``mujoco``), a :class:`~octoarm.stiffness.host.HostProbeable`;
* :mod:`octoarm.adapters.mjx`: the same model through MJX, a JAX
  :class:`~octoarm.stiffness.interface.ProbeableModel` and
  :class:`~octoarm.stiffness.limits.MechanicalModel` (extra ``mjx``).
"""
