"""The edges: atomic netCDF results with metadata, arm snapshots and animations.

STYLE.md test rules 11 (an interrupted export leaves no partial file; a
non-finite result raises instead of being written) and 12 (save-then-load
round-trips).
"""

from __future__ import annotations

import errno
import json
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from PIL import Image

import octoarm
from octoarm.io import netcdf
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.plot import arm as arm_plot

N_SEGMENTS = 5
ARM_LENGTH_M = 0.1
BASE_WIDTH_M = 0.02
TIP_WIDTH_M = 0.008

#: Vertex positions in mm are metres times 1e3 exactly up to float rounding
#: of one multiplication (relative 1e-16); 1e-12 mm is far above that.
MM_ATOL = 1e-12

CONFIG = {
    "title": "round trip",
    "seed": 7,
    "arm": {"n_segments": 5, "length_m": 0.1, "tapered": True, "widths_m": [0.02, 0.008]},
    "sim": {
        "dt_s": 1.0e-5,
        "duration_s": 0.5,
        "record": False,
        "schedule": {"kind": "travelling_wave", "speeds_m_per_s": [0.1, 0.2, 0.3]},
    },
    "sites": [0, 2, 4],
}


def _dataset() -> xr.Dataset:
    rng = np.random.default_rng(0)
    times = np.linspace(0.0, 0.5, 4)
    return xr.Dataset(
        data_vars={
            "stiffness": (
                ("time", "site", "row", "col"),
                rng.normal(size=(4, 3, 2, 2)),
                {"units": "N/m", "long_name": "stiffness matrix"},
            ),
            "n_probes": (("site",), np.array([16, 16, 17], dtype=np.int64)),
        },
        coords={
            "time": ("time", times, {"units": "s"}),
            "site": ("site", np.array([0, 2, 4])),
        },
        attrs={"experiment": "test", "converged": True, "note": None, "weights": [1.0, 2.0]},
    )


def _no_temp_files(folder: Path) -> bool:
    return not any(".tmp" in entry.name for entry in folder.iterdir())


# --------------------------------------------------------------------------- netCDF


def test_round_trip_keeps_data_coords_attrs_config_and_provenance(tmp_path: Path) -> None:
    ds = _dataset()
    path = netcdf.write_dataset(ds, tmp_path / "nested" / "run.nc", CONFIG)
    assert path == tmp_path / "nested" / "run.nc"
    assert _no_temp_files(path.parent)

    back = netcdf.read_dataset(path)
    np.testing.assert_array_equal(back["stiffness"].values, ds["stiffness"].values)
    np.testing.assert_array_equal(back["n_probes"].values, ds["n_probes"].values)
    np.testing.assert_array_equal(back["time"].values, ds["time"].values)
    np.testing.assert_array_equal(back["site"].values, ds["site"].values)
    assert back["stiffness"].dims == ("time", "site", "row", "col")
    assert back["stiffness"].attrs == {"units": "N/m", "long_name": "stiffness matrix"}
    assert back["time"].attrs["units"] == "s"

    # Attributes made netCDF-legal: bool -> int, None -> "none", list -> 1-D array.
    assert back.attrs["experiment"] == "test"
    assert back.attrs["converged"] == 1
    assert back.attrs["note"] == "none"
    np.testing.assert_array_equal(back.attrs["weights"], [1.0, 2.0])
    # ... on a copy: the caller's dataset is unchanged.
    assert ds.attrs["converged"] is True and ds.attrs["note"] is None

    assert netcdf.read_config(back) == CONFIG
    assert json.loads(back.attrs["config_json"]) == CONFIG
    for key, value in netcdf.provenance().items():
        assert isinstance(back.attrs[key], str)
        if key != "octoarm_created_utc":
            assert back.attrs[key] == value
    assert back.attrs["octoarm_version"] == octoarm.__version__

    # Loaded into memory and closed: the file can go while the data stays.
    path.unlink()
    assert float(back["stiffness"].sum()) == pytest.approx(float(ds["stiffness"].sum()))


def test_users_can_open_result_with_plain_xarray(tmp_path: Path) -> None:
    path = netcdf.write_dataset(_dataset(), tmp_path / "run.nc", CONFIG)
    with xr.open_dataset(path) as opened:
        assert opened["stiffness"].shape == (4, 3, 2, 2)
        assert netcdf.read_config(opened) == CONFIG


def test_dataset_without_config_reads_as_empty_config(tmp_path: Path) -> None:
    back = netcdf.read_dataset(netcdf.write_dataset(_dataset(), tmp_path / "run.nc"))
    assert netcdf.read_config(back) == {}
    with pytest.raises(ValueError, match="config_toml"):
        netcdf.read_config(xr.Dataset())


def test_provenance_never_fails_without_git(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_git(*args: object, **kwargs: object) -> None:
        raise FileNotFoundError("git")

    monkeypatch.setattr(netcdf.subprocess, "run", no_git)
    info = netcdf.provenance()
    assert info["octoarm_git_revision"] == "unknown"
    assert set(info) >= {
        "octoarm_version",
        "octoarm_git_revision",
        "octoarm_created_utc",
        "version_python",
        "version_jax",
        "version_numpy",
        "version_scipy",
        "version_xarray",
    }
    assert all(isinstance(value, str) and value for value in info.values())
    assert info["octoarm_created_utc"].endswith("+00:00")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("existing", [False, True])
def test_nonfinite_variable_raises_naming_it_and_writes_nothing(
    tmp_path: Path, bad: float, existing: bool
) -> None:
    path = tmp_path / "run.nc"
    if existing:
        netcdf.write_dataset(_dataset(), path, CONFIG)
        before = path.read_bytes()
    ds = _dataset().assign(bad_force=(("site",), np.array([1.0, bad, 3.0])))
    with pytest.raises(ValueError, match="bad_force"):
        netcdf.write_dataset(ds, path, CONFIG)
    if existing:
        assert path.read_bytes() == before
    else:
        assert not path.exists()
    assert _no_temp_files(tmp_path)


def test_allow_nonfinite_lets_a_named_variable_through(tmp_path: Path) -> None:
    ds = _dataset().assign(bend_point=(("time",), np.array([np.nan, 1.0, 2.0, np.nan])))
    path = netcdf.write_dataset(ds, tmp_path / "run.nc", allow_nonfinite=["bend_point"])
    assert np.isnan(netcdf.read_dataset(path)["bend_point"].values).sum() == 2
    with pytest.raises(ValueError, match="no_such_variable"):
        netcdf.write_dataset(ds, tmp_path / "other.nc", allow_nonfinite=["no_such_variable"])


def test_declared_missing_values_pass_the_check_but_inf_does_not(tmp_path: Path) -> None:
    """A NaN ``_FillValue`` declares NaN as missing (CF); inf stays an error; an integer keeps -1."""
    arc = np.array([np.nan, 0.01, 0.02, np.nan])
    ds = _dataset().assign(
        bend_arc_position=("time", arc, {"units": "m", "_FillValue": np.nan}),
        bend_site=("time", np.array([-1, 0, 1, -1]), {"units": "1", "_FillValue": -1}),
    )
    path = netcdf.write_dataset(ds, tmp_path / "run.nc")
    back = netcdf.read_dataset(path)
    np.testing.assert_array_equal(np.isnan(back["bend_arc_position"].values), np.isnan(arc))
    np.testing.assert_array_equal(np.isnan(back["bend_site"].values), [True, False, False, True])
    raw = xr.load_dataset(path, engine="h5netcdf", mask_and_scale=False)
    assert raw["bend_site"].dtype.kind == "i" and raw["bend_site"].attrs["_FillValue"] == -1
    with pytest.raises(ValueError, match="bend_arc_position"):
        netcdf.write_dataset(ds.assign(bend_arc_position=ds["bend_arc_position"].fillna(np.inf)),
                             tmp_path / "inf.nc")
    with pytest.raises(ValueError, match="undeclared"):  # NaN without a declared fill value
        netcdf.write_dataset(ds.assign(undeclared=("time", arc)), tmp_path / "nan.nc")


def _rich_dataset() -> xr.Dataset:
    """:func:`_dataset` with fill values, flags, booleans, text and coordinates besides the
    dimensions'."""
    ds = _dataset().assign(
        bend_arc_position=("time", np.array([np.nan, 0.01, 0.02, np.nan]),
                           {"units": "m", "_FillValue": np.nan}),
        bend_site=("time", np.array([-1, 0, 1, -1]), {"units": "1", "_FillValue": -1}),
    )
    ds = ds.assign(
        has_bend=("time", np.array([0, 1, 1, 0], dtype=np.int8),
                  {"flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "no yes"}),
        bent=("time", np.array([False, True, True, False])),
        case=("site", np.array(["base", "middle", "tip"])),
    ).assign_coords(site_arc=("site", np.array([0.0, 0.04, 0.08]), {"units": "m"}),
                    label=("site", np.array(["a", "bb", "ccc"])),
                    row=("row", np.array(["x", "y"])))
    return ds.assign_attrs(one=np.array([2.5]), empty="", count=3)


def test_write_and_load_returns_exactly_what_reading_the_file_gives(tmp_path: Path) -> None:
    """The written dataset, returned without reading the file back, is the one a reader loads:
    values, declared fill values decoded to NaN, attributes, configuration and checksum."""
    from octoarm.io.results import read_result

    ds = _rich_dataset()
    # the returned dataset is made in memory (xarray's coders, no HDF5 read) for plain
    # variables, decoded from the encoded file otherwise (here: a compressed variable)
    compressed = ds.copy()
    compressed["stiffness"].encoding = {"zlib": True, "complevel": 4}
    assert netcdf._decodes_in_memory(netcdf.prepare_dataset(ds, CONFIG))
    assert not netcdf._decodes_in_memory(netcdf.prepare_dataset(compressed, CONFIG))
    for case, data in (("plain", ds), ("compressed", compressed)):
        path = tmp_path / f"{case}.nc"
        returned = netcdf.write_and_load(data, path, CONFIG)
        read = read_result(path)
        xr.testing.assert_identical(returned, read)
        assert returned.attrs[netcdf.CHECKSUM_ATTR] == netcdf.data_checksum(read)
        assert list(returned.variables) == list(read.variables)  # the order too
        assert list(returned.attrs) == list(read.attrs)
        assert {k: type(v) for k, v in returned.attrs.items()} == \
            {k: type(v) for k, v in read.attrs.items()}
        for name, variable in read.variables.items():
            mine = returned[name]
            assert mine.dtype == variable.dtype, name
            assert {k: type(v) for k, v in mine.attrs.items()} == \
                {k: type(v) for k, v in variable.attrs.items()}, name
            for key in ("dtype", "coordinates"):  # what writing it again uses
                assert mine.encoding.get(key) == variable.encoding.get(key), (name, key)
            fill, read_fill = mine.encoding.get("_FillValue"), variable.encoding.get("_FillValue")
            assert type(fill) is type(read_fill) and (fill is None or np.array_equal(
                fill, read_fill, equal_nan=True)), name


def test_the_netcdf_c_and_h5netcdf_encoders_write_the_same_dataset(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A result encoded by netCDF-C (the writer) reads back exactly as the h5netcdf encoding
    it falls back to: values, attributes and the order of the variables; by either reader."""
    import h5py

    from octoarm.io.results import read_result

    ds = _rich_dataset()
    fast = read_result(netcdf.write_dataset(ds, tmp_path / "netcdf_c.nc", CONFIG))
    with h5py.File(tmp_path / "netcdf_c.nc", "r") as f:  # written by netCDF-C, not h5py
        assert "netcdf=" in str(f.attrs["_NCProperties"])
    monkeypatch.setattr(netcdf, "WRITER", "no-such-engine")  # the fallback
    slow = read_result(netcdf.write_dataset(ds, tmp_path / "h5netcdf.nc", CONFIG))
    with h5py.File(tmp_path / "h5netcdf.nc", "r") as f:
        assert "h5netcdf" in str(f.attrs["_NCProperties"])
    for name in ("octoarm_created_utc", "history"):  # the time of writing
        fast.attrs.pop(name), slow.attrs.pop(name)
    xr.testing.assert_identical(fast, slow)
    assert list(fast.variables) == list(slow.variables) == list(
        netcdf.write_and_load(ds, tmp_path / "again.nc", CONFIG).variables)
    # and netCDF-C (read_result's reader) reads each file as h5netcdf (its fallback) does
    for name in ("netcdf_c.nc", "h5netcdf.nc"):
        monkeypatch.setattr(netcdf, "READER", "netcdf4")
        by_netcdf_c = read_result(tmp_path / name)
        monkeypatch.setattr(netcdf, "READER", "no-such-engine")
        by_h5netcdf = read_result(tmp_path / name)
        xr.testing.assert_identical(by_netcdf_c, by_h5netcdf)
        assert list(by_netcdf_c.variables) == list(by_h5netcdf.variables)


def test_every_file_gets_the_cf_global_attributes(tmp_path: Path) -> None:
    from octoarm.io.cf import CONVENTIONS

    path = netcdf.write_dataset(_dataset().assign_attrs(title="a test"), tmp_path / "run.nc")
    first = netcdf.read_dataset(path)
    assert first.attrs["Conventions"] == CONVENTIONS == "CF-1.11"
    assert first.attrs["title"] == "a test"
    assert first.attrs["source"] == f"octoarm {first.attrs['octoarm_version']}"
    assert "Held, Yekutieli & Flash" in first.attrs["references"]
    assert first["time"].attrs["standard_name"] == "time"
    # a file read back and written again keeps its history and adds a line
    again = netcdf.read_dataset(netcdf.write_dataset(first, tmp_path / "again.nc"))
    assert again.attrs["history"].startswith(first.attrs["history"] + "\n")
    assert len(again.attrs["history"].splitlines()) == 2


@pytest.mark.parametrize("existing", [False, True])
def test_failure_mid_write_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, existing: bool
) -> None:
    path = tmp_path / "run.nc"
    if existing:
        netcdf.write_dataset(_dataset(), path, CONFIG)
        before = path.read_bytes()
    written_to: list[Path] = []

    def write_part_then_fail(self: Path, data: bytes) -> int:
        with open(self, "wb") as handle:
            handle.write(b"\x89HDF\r\n\x1a\n partial")
        written_to.append(Path(self))
        raise OSError(errno.ENOSPC, "No space left on device (simulated)")

    monkeypatch.setattr(Path, "write_bytes", write_part_then_fail)
    with pytest.raises(OSError, match="run.nc: the disk is full") as info:
        netcdf.write_dataset(_dataset(), path, CONFIG)
    monkeypatch.undo()
    assert ".tmp" not in str(info.value)  # names the file, not the hidden temporary one

    assert written_to and written_to[0] != path and written_to[0].parent == tmp_path
    assert not written_to[0].exists()
    if existing:
        assert path.read_bytes() == before
    else:
        assert not path.exists()
    assert sorted(tmp_path.iterdir()) == ([path] if existing else [])


def test_netcdf_attr_conversions() -> None:
    assert netcdf.netcdf_attr(True) == 1 and isinstance(netcdf.netcdf_attr(True), int)
    assert netcdf.netcdf_attr(np.bool_(False)) == 0
    assert netcdf.netcdf_attr(None) == "none"
    assert netcdf.netcdf_attr(np.float64(2.5)) == 2.5
    np.testing.assert_array_equal(netcdf.netcdf_attr([True, False]), [1, 0])
    assert json.loads(netcdf.netcdf_attr({"a": [1, None]})) == {"a": [1, None]}
    assert json.loads(netcdf.netcdf_attr(["x", "y"])) == ["x", "y"]
    assert json.loads(netcdf.netcdf_attr([[1, 2], [3, 4]])) == [[1, 2], [3, 4]]


# --------------------------------------------------------------------------- plots


def _bending_arm(n_times: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tapered 5-segment arm along +x bending into an arc of growing curvature.

    Returns times (T,) s, positions (T, N+1, 2, 2) m, activations (T, N).
    """
    times = np.linspace(0.0, 1.0, n_times)
    s = np.linspace(0.0, ARM_LENGTH_M, N_SEGMENTS + 1)
    half_width = 0.5 * np.linspace(BASE_WIDTH_M, TIP_WIDTH_M, N_SEGMENTS + 1)
    positions = np.empty((n_times, N_SEGMENTS + 1, 2, 2))
    activations = np.empty((n_times, N_SEGMENTS))
    for i, t in enumerate(times):
        angle = t * (np.pi / 2) * s / ARM_LENGTH_M  # tangent angle along the arc
        mid_angle = 0.5 * (angle[1:] + angle[:-1])
        steps = np.diff(s)[:, None] * np.stack([np.cos(mid_angle), np.sin(mid_angle)], axis=-1)
        centre = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
        normal = np.stack([-np.sin(angle), np.cos(angle)], axis=-1)
        positions[i, :, VENTRAL] = centre - half_width[:, None] * normal
        positions[i, :, DORSAL] = centre + half_width[:, None] * normal
        activations[i] = np.clip(t * np.linspace(1.0, 0.2, N_SEGMENTS), 0.0, 1.0)
    return times, positions, activations


def _new_axes() -> Axes:
    figure = Figure()
    FigureCanvasAgg(figure)
    return figure.add_subplot()


def test_draw_arm_quadrilaterals_colours_and_labels() -> None:
    _, positions, _ = _bending_arm(3)
    values = np.linspace(0.0, 1.0, N_SEGMENTS)
    ax = _new_axes()
    artists = arm_plot.draw_arm(ax, positions[2], values)

    polygons = [path.vertices[:4] for path in artists.segments.get_paths()]
    assert len(polygons) == N_SEGMENTS
    for k, vertices in enumerate(polygons):
        expected = 1e3 * np.array(
            [
                positions[2, k, VENTRAL],
                positions[2, k + 1, VENTRAL],
                positions[2, k + 1, DORSAL],
                positions[2, k, DORSAL],
            ]
        )
        np.testing.assert_allclose(vertices, expected, rtol=0, atol=MM_ATOL)

    artists.segments.update_scalarmappable()
    low, high = artists.segments.get_facecolor()[[0, -1], :3]
    assert low[1] > low[0]  # activation 0: green over red
    assert high[0] > high[1]  # activation 1: red over green
    mid = np.array(mcolors.to_rgb(arm_plot.ACTIVATION_CMAP(0.5)))
    assert mid[0] > 0.5 and mid[1] > 0.5 and mid[2] < 0.5  # activation 0.5: yellow
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"
    assert ax.get_aspect() == 1.0
    assert artists.outline is not None
    ring = artists.outline.get_xydata()
    assert ring.shape == (2 * (N_SEGMENTS + 1) + 1, 2)
    np.testing.assert_allclose(ring[0], ring[-1])

    with pytest.raises(ValueError, match=r"segment_values must have shape \(N=5,\)"):
        arm_plot.draw_arm(ax, positions[0], np.zeros(4))


def test_plot_snapshots_writes_pngs_with_fixed_limits(tmp_path: Path) -> None:
    times, positions, activations = _bending_arm(11)
    paths = arm_plot.plot_snapshots(
        times, positions, activations, tmp_path / "figs", n_snapshots=4, prefix="bend"
    )
    assert [p.name for p in paths] == [
        "bend_snapshot_00.png",
        "bend_snapshot_01.png",
        "bend_snapshot_02.png",
        "bend_snapshot_03.png",
        "bend_snapshots.png",
    ]
    sizes = set()
    for path in paths:
        with Image.open(path) as image:
            assert image.format == "PNG"
            image.load()
            if "_snapshot_" in path.name:
                sizes.add(image.size)
    assert len(sizes) == 1  # every single-snapshot frame has the same size
    assert _no_temp_files(tmp_path / "figs")
    np.testing.assert_array_equal(arm_plot.frame_indices(11, 4), [0, 3, 7, 10])


def test_animate_arm_writes_multi_frame_gif_and_calls_overlay(tmp_path: Path) -> None:
    times, positions, activations = _bending_arm(30)
    calls: list[int] = []

    def overlay(ax: Axes, frame_index: int) -> None:
        calls.append(frame_index)
        tip = 1e3 * positions[frame_index, -1].mean(axis=0)
        ax.add_patch(Ellipse(tip, width=10.0, height=4.0, angle=30.0, fill=False))

    path = arm_plot.animate_arm(
        times,
        positions,
        activations,
        tmp_path / "anim" / "bend.gif",
        fps=10,
        max_frames=8,
        overlay=overlay,
    )
    assert path == tmp_path / "anim" / "bend.gif"
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 8
    assert calls == arm_plot.frame_indices(30, 8).tolist()
    assert calls[0] == 0 and calls[-1] == 29
    assert _no_temp_files(path.parent)


def test_animate_arm_failure_leaves_no_gif(tmp_path: Path) -> None:
    times, positions, activations = _bending_arm(5)

    def failing_overlay(ax: Axes, frame_index: int) -> None:
        if frame_index == 2:
            raise RuntimeError("overlay failed")

    with pytest.raises(RuntimeError, match="overlay failed"):
        arm_plot.animate_arm(
            times, positions, activations, tmp_path / "bend.gif", overlay=failing_overlay
        )
    assert list(tmp_path.iterdir()) == []
