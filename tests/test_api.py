"""The one configuration: profiles, merging, overrides, packaged defaults, and the registry."""

from __future__ import annotations

import pytest

from octoarm.experiments.common import study_config
from octoarm.experiments.registry import ENTRIES, STUDY_NAMES, entry, get_study
from octoarm.io.config import (
    ConfigError,
    load_config,
    merge,
    nest,
    packaged_config,
    parse_config,
)


def test_nest_and_merge():
    assert nest({"probe.force_n": 0.1, "arm": {"n_segments": 3}}) == {
        "probe": {"force_n": 0.1}, "arm": {"n_segments": 3}}
    base = {"arm": {"n_segments": 20, "length_m": 0.24}, "activation": {"kind": "wave", "tau_s": 0.1}}
    merged = merge(base, {"arm": {"n_segments": 3}})
    assert merged["arm"] == {"n_segments": 3, "length_m": 0.24}
    # a variant table whose variant changes is replaced: the wave's keys do not apply to a bend
    bend = merge(base, {"activation": {"kind": "bend", "dorsal": 0.3, "ventral": 0.2}})
    assert bend["activation"] == {"kind": "bend", "dorsal": 0.3, "ventral": 0.2}
    assert base["arm"]["n_segments"] == 20  # inputs unchanged


def test_profile_applies_over_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[simulation]\nrtol = 1e-6\n[profile.fast.simulation]\nrtol = 1e-3\n")
    assert load_config(path).simulation.rtol == 1e-6
    assert load_config(path, profile="fast").simulation.rtol == 1e-3
    with pytest.raises(ConfigError, match="profile 'slow' is not in this configuration"):
        load_config(path, profile="slow")


def test_replace_validates_dotted_keys():
    cfg = parse_config({})
    assert cfg.replace({"probe.force_n": 0.1}).probe.force_n == 0.1
    with pytest.raises(ConfigError, match=r"probe\.force_n = -1"):
        cfg.replace({"probe.force_n": -1})
    with pytest.raises(ConfigError, match=r"probe\.forse_n: unknown key.*'force_n'"):
        cfg.replace({"probe.forse_n": 0.1})


def test_every_study_reads_its_table_from_its_packaged_file():
    for e in ENTRIES:
        data = packaged_config(e.config_name)
        assert e.name in data["study"], e.name  # the defaults live in configs/, nowhere else
        cfg = get_study(e.name).default_config()
        assert getattr(cfg.study, e.name) is not None
        quick = get_study(e.name).default_config(quick=True)
        assert quick.to_dict() != cfg.to_dict() or e.name == "theory", e.name


def test_study_config_layers_file_quick_and_overrides(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[arm]\nn_segments = 4\n[probe]\nforce_n = 0.02\n")
    study = get_study("reaching")
    cfg = study_config(study, path, quick=True, overrides={"study.reaching.probe_dt_s": 0.05})
    assert cfg.arm.n_segments == 4 and cfg.probe.force_n == 0.02   # the user's file
    assert cfg.initial.posture == "bent"                            # the packaged defaults
    assert cfg.simulation.rtol == 1e-4                              # the quick profile
    assert cfg.study.reaching.probe_dt_s == 0.05                    # the override, last
    # a Config is taken as resolved (no profile applied twice), and an error names the file
    assert study_config(study, cfg) == cfg
    path.write_text("[probe]\nforce_n = 'big'\n")
    with pytest.raises(ConfigError, match=r"mine\.toml: probe\.force_n = 'big'"):
        study_config(study, path)


def test_registry_names_and_lookup():
    assert STUDY_NAMES == ("reaching", "bending", "theory", "robustness", "probe_interval")
    assert entry("probe-interval").name == "probe_interval"
    assert get_study("probe-interval") is get_study("probe_interval")
    with pytest.raises(ValueError, match="unknown study 'reach'; known: reaching"):
        entry("reach")
    for e in ENTRIES:
        study = get_study(e.name)
        assert study.name == e.name and study.file_name == f"{e.name}.nc"
        assert study.needs_reaching == (e.name in ("theory", "robustness", "probe_interval"))


def test_code_version_follows_the_computing_code_only(tmp_path):
    import shutil
    from pathlib import Path

    import octoarm
    from octoarm.experiments.common import code_version

    root = tmp_path / "octoarm"
    shutil.copytree(Path(octoarm.__file__).parent, root,
                    ignore=shutil.ignore_patterns("__pycache__"))
    before = code_version(root)
    for edit in ("report/html.py", "plot/stiffness.py", "cli.py", "experiments/reproduce.py"):
        (root / edit).write_text((root / edit).read_text() + "\n# a comment\n")
        assert code_version(root) == before, edit  # figures, report, CLI: results are kept
    for edit in ("model/forces.py", "stiffness/fit.py", "experiments/reaching.py", "io/config.py"):
        (root / edit).write_text((root / edit).read_text() + "\n# a comment\n")
        changed = code_version(root)
        assert changed != before, edit  # the code that computes: results are recomputed
        before = changed
