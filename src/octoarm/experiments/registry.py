"""The registry of the paper's studies, in the order ``octoarm reproduce`` runs them.

Each study is described here by a :class:`StudyEntry` (cheap: nothing is
imported), so that the command line can list the studies and build their
subcommands without loading JAX; :func:`get_study` loads the study itself,
an :class:`~octoarm.experiments.common.AbstractStudy` whose class takes its
name, title and flags from its entry.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from octoarm.experiments.common import AbstractStudy


@dataclasses.dataclass(frozen=True)
class StudyEntry:
    """What the registry knows of a study before loading it.

    ``name``: the command and file name; ``title``: one line; ``config_name``:
    the packaged configuration with its defaults (``[study.<name>]``);
    ``needs_reaching``: it reads the reaching study's dataset; ``in_quick``:
    part of ``reproduce --quick``; ``second_process``: runs in ``reproduce``'s
    second process; ``target``: ``"module:Class"`` of the study.
    """

    name: str
    title: str
    config_name: str
    needs_reaching: bool
    in_quick: bool
    second_process: bool
    target: str


#: Every study, in the order they run (a study that reads the reaching dataset comes after it).
ENTRIES: tuple[StudyEntry, ...] = (
    StudyEntry("reaching", "the paper's reaching study: stiffness ellipses at every site and time "
               "(Figs. 1-3)", "reaching", False, True, False,
               "octoarm.experiments.reaching:ReachingStudy"),
    StudyEntry("bending", "the paper's bending sweep: steady bends from -63 to +63 deg, ellipses "
               "at every site (Figs. 4-6)", "bending", False, True, True,
               "octoarm.experiments.bending:BendingStudy"),
    StudyEntry("theory", "the paper's analytic models against the simulated stiffness at the end "
               "of reaching (Figs. 11-12)", "reaching", True, True, True,
               "octoarm.experiments.theory:TheoryStudy"),
    StudyEntry("robustness", "the paper's robustness check: tangential stiffness at 0.1 N vs "
               "0.01 N per segment, and force and probe-interval sweeps (Fig. 13)", "reaching",
               True, True, False, "octoarm.experiments.robustness:RobustnessStudy"),
    StudyEntry("probe_interval", "the stiffness estimate against the probe interval, with its "
               "instantaneous and relaxed limits", "reaching", True, False, True,
               "octoarm.experiments.probe_interval:ProbeIntervalStudy"),
)

#: The studies' names, in order.
STUDY_NAMES: tuple[str, ...] = tuple(e.name for e in ENTRIES)


def entry(name: str) -> StudyEntry:
    """The entry of the study called ``name`` (``-`` and ``_`` alike); ValueError naming the
    known ones."""
    key = name.strip().replace("-", "_")
    for e in ENTRIES:
        if e.name == key:
            return e
    raise ValueError(f"unknown study {name!r}; known: {', '.join(STUDY_NAMES)}")


@functools.cache
def _load(name: str) -> AbstractStudy:
    module, cls = entry(name).target.split(":")
    return getattr(importlib.import_module(module), cls)()


def get_study(name: str) -> AbstractStudy:
    """The study called ``name`` (loaded on first use)."""
    return _load(entry(name).name)


def __getattr__(name: str) -> Any:
    if name == "STUDIES":  # every study, loaded: tuple[AbstractStudy, ...]
        return tuple(get_study(e.name) for e in ENTRIES)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ENTRIES", "STUDIES", "STUDY_NAMES", "StudyEntry", "entry", "get_study"]
