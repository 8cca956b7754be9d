"""Issue 20's corpus: nothing a user does gets a traceback or loses work.

Each case class is one parametrised test; every case asserts the documented
exit status (docs/errors.md), a one-line message naming the culprit, no
traceback, no stray temporary file and the previous good result intact.
Cheap: ``octoarm simulate`` on a 3-segment arm for 0.02 s, in this process
(one compilation shared by every case); subprocesses only where a signal is
sent.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from octoarm.cli import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_OUTPUT,
    main,
)
from octoarm.io.errors import OutputError, ResultError
from octoarm.io.netcdf import CHECKSUM_ATTR, write_dataset
from octoarm.io.results import check_output_folder, read_result, remove_stale_temporaries

TINY_TOML = """
[arm]
n_segments = 3
length_m = 0.06
width_base_m = 0.01
width_tip_m = 0.004

[activation]
kind = "constant"
values = 0.3

[simulation]
duration_s = 0.02
output_dt_s = 0.005
"""


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A folder holding the tiny configuration and its simulated result (``good.nc``)."""
    folder = tmp_path_factory.mktemp("good")
    (folder / "tiny.toml").write_text(TINY_TOML)
    assert main(["--compile-cache", "none", "simulate", str(folder / "tiny.toml"), "-o",
                 str(folder / "good.nc"), "--no-progress"]) == EXIT_OK
    return folder


def _stray(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if ".tmp" in p.name]


def _fails(capsys, args, code, *names) -> str:
    """Run the command line; assert status ``code`` and one line naming ``names``, no traceback."""
    status = main(["--compile-cache", "none", *args])
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert status == code, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in captured.err + captured.out
    assert err.startswith("octoarm ")
    for name in names:
        assert str(name) in err, err
    return err


# --------------------------------------------------------------------------- config


CONFIG_CASES = {
    "typo": (TINY_TOML.replace("length_m", "lenght_m"), ["arm.lenght_m"]),
    "wrong type": (TINY_TOML.replace("n_segments = 3", "n_segments = 3.5"), ["arm.n_segments"]),
    "negative": (TINY_TOML.replace("duration_s = 0.02", "duration_s = -1"), ["duration_s"]),
    "not toml": ("[arm\nn_segments = 3", ["not valid TOML"]),
    "empty": ("", ["holds no configuration"]),
    "rtol below rounding": (TINY_TOML + "rtol = 1e-15\n", ["simulation.rtol", "1e-15"]),
    "activation above 1": (TINY_TOML.replace("values = 0.3", "values = 1.5"), ["1.5"]),
    "radius inside the width": (TINY_TOML + '\n[initial]\nposture = "bent"\nstraight_length_m = 0.02\n'
                                'radius_m = 0.001\n',
                                ["radius_m"]),
}


@pytest.mark.parametrize("text,names", CONFIG_CASES.values(), ids=CONFIG_CASES.keys())
def test_config_case_is_one_line_exit_2(good, tmp_path, capsys, text, names):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    out = tmp_path / "out.nc"
    shutil.copy(good / "good.nc", out)
    before = out.read_bytes()
    _fails(capsys, ["simulate", str(config), "-o", str(out), "--no-progress"], EXIT_ERROR, *names)
    assert out.read_bytes() == before
    assert not _stray(tmp_path)


def test_a_byte_order_mark_is_accepted(good, tmp_path, capsys):
    config = tmp_path / "bom.toml"
    config.write_bytes(b"\xef\xbb\xbf" + TINY_TOML.encode())
    shutil.copy(good / "good.nc", tmp_path / "out.nc")
    assert main(["--compile-cache", "none", "simulate", str(config), "-o",
                 str(tmp_path / "out.nc"), "--no-progress"]) == EXIT_OK
    assert "already holds" in capsys.readouterr().out


#: Malformed configurations (file, --set, --config) each command refuses before JAX loads.
BEFORE_JAX = {
    "simulate: typo in the file": (["simulate", "{bad}", "-o", "{d}/o.nc"], "arm.lenght_m"),
    "simulate: bad --set": (["simulate", "{tiny}", "-o", "{d}/o.nc", "--set",
                             "arm.n_segments=2.5"], "arm.n_segments"),
    "study: bad --set": (["reaching", "--quick", "-o", "{d}/r", "--set", "probe.force_n=-1"],
                         "probe.force_n"),
    "study: bad --probe-interval-s": (["theory", "-o", "{d}/t", "--probe-interval-s", "0"],
                                      "probe.interval_s"),
    "reproduce: bad --config": (["reproduce", "--quick", "-o", "{d}/q", "--config", "{bad}"],
                                "arm.lenght_m"),
}


def test_a_malformed_configuration_is_refused_before_jax_loads(tmp_path):
    # one fresh process runs every case: none may import JAX, equinox or xarray
    (tmp_path / "tiny.toml").write_text(TINY_TOML)
    (tmp_path / "bad.toml").write_text(TINY_TOML.replace("length_m", "lenght_m"))
    where = {"bad": tmp_path / "bad.toml", "tiny": tmp_path / "tiny.toml", "d": tmp_path}
    cases = [[a.format(**where) for a in args] for args, _ in BEFORE_JAX.values()]
    code = ("import contextlib, io, json, sys\nfrom octoarm.cli import main\nout = []\n"
            f"for args in {cases!r}:\n"
            "    err = io.StringIO()\n"
            "    with contextlib.redirect_stderr(err):\n"
            "        out.append([main(args), err.getvalue()])\n"
            "heavy = [m for m in ('jax', 'equinox', 'xarray') if m in sys.modules]\n"
            "print(json.dumps([out, heavy]))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=_env(), timeout=120)
    assert done.returncode == 0, done.stderr
    import json

    results, heavy = json.loads(done.stdout.strip().splitlines()[-1])
    for (name, (_, key)), (status, err) in zip(BEFORE_JAX.items(), results):
        assert status == EXIT_ERROR, (name, err)
        assert len(err.strip().splitlines()) == 1 and key in err, (name, err)
    assert heavy == []


def test_the_schema_defaults_are_the_builders():
    from octoarm.io.config import _DEFAULTS, POSITION_ATOL_M, VELOCITY_ATOL_M_S, builder_defaults

    built = builder_defaults()
    for name, table in _DEFAULTS.items():
        assert table == built[name], name
    assert built["_ATOL"] == {"position": POSITION_ATOL_M, "velocity": VELOCITY_ATOL_M_S}


def test_the_progress_bar_draws_its_end_once(good, tmp_path, monkeypatch, capsys):
    # a clock 10 s further at every reading: the bar's 3 s delay passes and every update is due
    import itertools

    import tqdm.std

    clock = itertools.count(0.0, 10.0)
    monkeypatch.setattr(tqdm.std, "time", lambda: float(next(clock)))
    config = tmp_path / "t.toml"
    config.write_text(TINY_TOML.replace("duration_s = 0.02", "duration_s = 0.03"))
    assert main(["--compile-cache", "none", "simulate", str(config), "-o",
                 str(tmp_path / "p.nc")]) == EXIT_OK
    frames = [f.strip() for f in capsys.readouterr().err.replace("\n", "\r").split("\r")]
    drawn = [f for f in frames if "sim-s" in f or " s [" in f]
    assert drawn, "no progress bar drawn"
    assert sum("100%" in f for f in drawn) == 1, drawn
    assert drawn[-1].startswith("100%"), drawn


# --------------------------------------------------------------------------- CLI misuse


def test_compile_cache_that_is_a_file(good, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    status = main(["--compile-cache", str(afile), "simulate", str(good / "tiny.toml"), "-o",
                   str(tmp_path / "o.nc")])
    err = capsys.readouterr().err.strip()
    assert status == EXIT_ERROR and str(afile) in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("args", [
    ["simulate"],
    ["plot-arm", "x.nc", "-o", "d", "--snapshots", "many"],
    ["reproduce", "-o", "d", "--studies", "nonsense"],
    ["reproduce", "-o", "d", "--workers", "3"],
    ["no-such-command"],
], ids=["missing args", "non-integer", "unknown study", "workers", "unknown command"])
def test_bad_arguments_exit_2(args, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == EXIT_ERROR
    assert "Traceback" not in capsys.readouterr().err


def test_debug_shows_the_traceback(tmp_path, capsys):
    (tmp_path / "t.txt").write_text("hello")
    status = main(["--debug", "plot-arm", str(tmp_path / "t.txt"), "-o", str(tmp_path / "p")])
    err = capsys.readouterr().err
    assert status == EXIT_ERROR and "Traceback" in err and "text file" in err


# --------------------------------------------------------------------------- foreign files


def _foreign(kind: str, folder: Path, good: Path) -> Path:
    path = folder / f"{kind.replace(' ', '_')}.nc"
    if kind == "text":
        path.write_text("hello, world\n")
    elif kind == "garbage":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "toml":
        path.write_text(TINY_TOML)
    elif kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes((good / "good.nc").read_bytes()[:3000])
    elif kind == "foreign netcdf":
        xr.Dataset({"time": ("time", [0.0, 1.0])}).to_netcdf(path, engine="h5netcdf")
    elif kind == "missing":
        pass
    return path


FOREIGN = {
    "text": ["text file"],
    "garbage": ["binary file"],
    "toml": ["TOML file"],
    "folder": ["folder"],
    "empty": ["empty file"],
    "truncated": ["truncated"],
    "foreign netcdf": ["not an octoarm result", "octoarm_version"],
    "missing": ["does not exist"],
}


@pytest.mark.parametrize("kind", FOREIGN, ids=FOREIGN.keys())
@pytest.mark.parametrize("command", ["plot-arm", "theory --reaching-dataset",
                                     "robustness --reaching-dataset"])
def test_foreign_input_file(good, tmp_path, capsys, kind, command):
    path = _foreign(kind, tmp_path, good)
    if command == "plot-arm":
        args = ["plot-arm", str(path), "-o", str(tmp_path / "images")]
    else:
        name, option = command.split()
        args = [name, "--quick", "-o", str(tmp_path / "study"), option, str(path), "--no-figures"]
    _fails(capsys, args, EXIT_ERROR, path, *FOREIGN[kind])
    assert not _stray(tmp_path)


def test_a_result_lacking_what_the_command_needs(good, tmp_path, capsys):
    ds = read_result(good / "good.nc").drop_vars("positions")
    path = write_dataset(ds, tmp_path / "partial.nc", {"arm": {}})
    _fails(capsys, ["plot-arm", str(path), "-o", str(tmp_path / "p")], EXIT_ERROR, path,
           "positions", "plot-arm")


# --------------------------------------------------------------------------- output location


def _output_case(kind: str, folder: Path) -> tuple[list[str], Path, int]:
    afile = folder / "afile"
    afile.write_text("keep me")
    if kind == "simulate under a file":
        return ["-o", str(afile / "out.nc")], afile / "out.nc", EXIT_OUTPUT
    if kind == "simulate onto a folder":
        (folder / "adir").mkdir()
        return ["-o", str(folder / "adir")], folder / "adir", EXIT_OUTPUT
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["simulate under a file", "simulate onto a folder"])
def test_output_location_refused_before_computing(good, tmp_path, capsys, kind):
    options, culprit, code = _output_case(kind, tmp_path)
    _fails(capsys, ["simulate", str(good / "tiny.toml"), *options], code, culprit)
    assert (tmp_path / "afile").read_text() == "keep me"
    assert not _stray(tmp_path)


@pytest.mark.parametrize("command", ["reaching", "bending", "reproduce"])
def test_study_output_that_is_a_file_is_refused_before_computing(tmp_path, capsys, command):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    _fails(capsys, [command, "--quick", "-o", str(afile)], EXIT_OUTPUT, afile, "folder")
    assert afile.read_text() == "keep me"


def _mount_tmpfs(folder: Path, size: str, *options: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    if sys.platform != "linux" or os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    opts = ",".join((f"size={size}", *options))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(folder)],
                          capture_output=True)
    return done.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (Linux, root); skipped where it cannot be mounted."""
    folder = tmp_path / "small"
    if not _mount_tmpfs(folder, "1m"):
        pytest.skip("cannot mount a tmpfs here (needs Linux and root)")
    yield folder
    subprocess.run(["umount", str(folder)], check=False)


def test_a_full_disk_is_refused_before_computing(good, small_disk, capsys):
    out = small_disk / "out.nc"
    _fails(capsys, ["simulate", str(good / "tiny.toml"), "-o", str(out)], EXIT_OUTPUT, out,
           "free")
    assert not list(small_disk.iterdir())


def test_a_disk_filling_during_the_write_names_the_file(small_disk):
    out = small_disk / "big.nc"
    big = xr.Dataset({"x": ("n", np.arange(400_000, dtype=float))})  # 3.2 MB
    with pytest.raises(OutputError, match="big.nc: the disk is full") as info:
        write_dataset(big, out, {})
    assert ".tmp" not in str(info.value)
    assert not list(small_disk.iterdir())


def test_a_read_only_disk_names_the_output(good, tmp_path, capsys):
    folder = tmp_path / "ro"
    if not _mount_tmpfs(folder, "4m", "ro"):
        pytest.skip("cannot mount a read-only tmpfs here (needs Linux and root)")
    try:
        out = folder / "out.nc"
        err = _fails(capsys, ["simulate", str(good / "tiny.toml"), "-o", str(out)], EXIT_OUTPUT,
                     folder, "read-only")
        assert ".tmp" not in err
    finally:
        subprocess.run(["umount", str(folder)], check=False)


# --------------------------------------------------------------------------- cache corruption


def _corrupt(path: Path, kind: str) -> None:
    data = bytearray(path.read_bytes())
    if kind == "metadata":  # random bytes in the middle, header intact
        middle = len(data) // 2
        data[middle:middle + 2000] = np.random.default_rng(1).bytes(2000)
    elif kind == "raw data":  # one value of a contiguous variable, found by its bytes
        import h5py

        with h5py.File(path, "r") as handle:
            offset = handle["positions"].id.get_offset()
        assert offset is not None
        data[offset:offset + 8] = np.float64(0.123456).tobytes()
    elif kind == "truncated":
        del data[len(data) // 3:]
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("kind", ["metadata", "raw data", "truncated"])
def test_a_corrupted_cached_result_is_recomputed(good, tmp_path, capsys, kind):
    out = tmp_path / "out.nc"
    shutil.copy(good / "good.nc", out)
    _corrupt(out, kind)
    status = main(["--compile-cache", "none", "simulate", str(good / "tiny.toml"), "-o", str(out),
                   "--no-progress"])
    captured = capsys.readouterr()
    assert status == EXIT_OK, captured.err
    assert "Traceback" not in captured.err
    assert "cannot be reused" in captured.out and "wrote" in captured.out
    fresh = read_result(out)  # whole again, its checksum checked
    np.testing.assert_array_equal(fresh["positions"].values,
                                  read_result(good / "good.nc")["positions"].values)
    assert not _stray(tmp_path)


def test_the_checksum_finds_a_changed_value(good, tmp_path):
    path = tmp_path / "c.nc"
    shutil.copy(good / "good.nc", path)
    _corrupt(path, "raw data")
    assert CHECKSUM_ATTR in xr.open_dataset(path, engine="h5netcdf").attrs
    with pytest.raises(ResultError, match="checksum"):
        read_result(path)


# --------------------------------------------------------------------------- concurrent writers


def test_two_writers_at_once_leave_one_whole_result(good, tmp_path):
    ds = read_result(good / "good.nc")
    out = tmp_path / "same.nc"
    errors = []

    def write(k):
        try:
            for _ in range(5):
                write_dataset(ds, out, {"writer": k})
                read_result(out)
        except Exception as error:  # noqa: BLE001 - the test reports any
            errors.append(error)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert read_result(out)["positions"].shape == ds["positions"].shape
    assert not _stray(tmp_path)


def test_two_processes_writing_one_result_leave_one_whole_result(good, tmp_path):
    # two processes rewrite the same file over the same 3 s, each its own configuration
    out = tmp_path / "same.nc"
    start = time.time() + 8.0  # both have imported by then
    code = ("import sys, time\nfrom octoarm.io.netcdf import write_dataset\n"
            "from octoarm.io.results import read_result\n"
            "ds = read_result(sys.argv[1])\nstart = float(sys.argv[4])\n"
            "time.sleep(max(0.0, start - time.time()))\nn = 0\n"
            "while time.time() < start + 3.0 or n == 0:\n"
            "    write_dataset(ds, sys.argv[2], {'writer': int(sys.argv[3])})\n    n += 1\n"
            "print(n)\n")
    writers = [subprocess.Popen([sys.executable, "-c", code, str(good / "good.nc"), str(out),
                                 str(k), repr(start)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=_env()) for k in (1, 2)]
    for writer in writers:
        printed, err = writer.communicate(timeout=120)
        assert writer.returncode == 0, err
        assert int(printed) >= 1
    from octoarm.io.netcdf import read_config

    ds = read_result(out)  # whole: its data checksum checked
    np.testing.assert_array_equal(ds["positions"].values,
                                  read_result(good / "good.nc")["positions"].values)
    assert read_config(ds)["writer"] in (1, 2)
    assert not _stray(tmp_path)


def test_stale_temporaries_removed_live_ones_kept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = [tmp_path / f".reaching.nc.{dead}.abcd1234.tmp.nc",
             tmp_path / f".fig1_probe.png.{dead}.x1y2z3w4.tmp.png"]
    live = tmp_path / f".other.nc.{os.getpid()}.abcd1234.tmp.nc"
    for path in (*stale, live):
        path.write_bytes(b"")
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(removed) == sorted(stale)
    assert live.exists()
    check_output_folder(tmp_path)  # what every command runs first
    assert live.exists()


# --------------------------------------------------------------------------- interruption


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


#: The command line as a terminal starts it, where Ctrl-C raises KeyboardInterrupt. A child
#: inherits an ignored SIGINT from its parent, and Python leaves it ignored; a shell without job
#: control starts a background command (``make test &``) with SIGINT ignored, and both tests
#: below then failed: the command ran on through the Ctrl-C. How the suite was started must
#: not decide them.
CLI = [sys.executable, "-c",
       "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
       "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
       "from octoarm.cli import main; sys.exit(main())"]


def _start_simulate(folder: Path, duration_s: float) -> subprocess.Popen:
    config = folder / "long.toml"
    config.write_text(TINY_TOML.replace("duration_s = 0.02", f"duration_s = {duration_s}"))
    return subprocess.Popen(
        [*CLI, "--compile-cache", "none", "simulate", str(config),
         "-o", str(folder / "out.nc"), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())


def _wait_for_line(process: subprocess.Popen, text: str, timeout_s: float = 240.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if text in line:
            return
        if not line and process.poll() is not None:
            raise AssertionError(f"exited {process.returncode}: {process.stderr.read()}")
    raise AssertionError(f"no {text!r} within {timeout_s} s")


def test_a_finished_program_runs_its_exit_handlers_and_keeps_its_status(tmp_path):
    # the program skips Python's teardown after its command (cli._leave), but not the exit
    # handlers (multiprocessing's, logging's, a caller's), and it keeps the command's status
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    program = [sys.executable, "-c",
               "import atexit, sys; atexit.register(print, 'exit handler ran', flush=True); "
               "from octoarm.cli import main; sys.exit(main())"]
    done = subprocess.run([*program, "--compile-cache", "none", "simulate", str(config),
                           "-o", str(tmp_path / "out.nc"), "--no-progress"],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith("exit handler ran"), done.stdout
    assert float(read_result(tmp_path / "out.nc")["time"][-1]) == pytest.approx(0.02)  # whole
    failed = subprocess.run([*program, "simulate", str(tmp_path / "missing.toml")],
                            capture_output=True, text=True, env=_env(), timeout=300)
    assert failed.returncode == EXIT_ERROR, failed.stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_simulate_stops_cleanly(good, tmp_path, signum):
    out = tmp_path / "out.nc"
    shutil.copy(good / "good.nc", out)  # the previous good result, of another configuration
    before = out.read_bytes()
    process = _start_simulate(tmp_path, 30.0)
    try:
        _wait_for_line(process, "simulating")
        time.sleep(1.0)
        process.send_signal(signum)
        _, err = process.communicate(timeout=30)  # promptly: not the 30 s simulated run
    finally:
        process.kill()
    assert process.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "interrupted" in err and "rerun" in err
    assert out.read_bytes() == before
    assert not _stray(tmp_path)


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, theirs, ...), from /proc or psutil."""
    try:
        import psutil

        return [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except ImportError:
        parent = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            with contextlib.suppress(OSError, IndexError, ValueError):
                parent[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        found, frontier = [], [pid]
        while frontier:
            kids = [c for c, p in parent.items() if p in frontier]
            found += kids
            frontier = kids
        return found


def _all_gone(pids, timeout_s: float) -> list[int]:
    """Wait up to ``timeout_s`` for every pid to stop running; those still running (killed)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(_running(p) for p in pids):
        time.sleep(0.2)
    alive = [p for p in pids if _running(p)]
    for p in alive:
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)
    return alive


def test_interrupted_reproduce_stops_its_second_process_and_names_what_finished(tmp_path):
    # the tiny arm: start-up dominates; Ctrl-C (SIGINT to the process group) once the second
    # process is running beside the first
    (tmp_path / "tiny.toml").write_text("[arm]\nn_segments = 3\n")  # square and tapered arms
    out = tmp_path / "quick"
    process = subprocess.Popen(
        [*CLI, "--compile-cache", "none", "reproduce", "--quick",
         "--config", str(tmp_path / "tiny.toml"), "-o", str(out), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
        start_new_session=True)
    children = []
    try:
        _wait_for_line(process, "(second process)")
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not children:
            children = _descendants(process.pid)
            time.sleep(0.1)
        assert children, "no second process started"
        time.sleep(0.5)
        children = _descendants(process.pid)  # the resource tracker and the second process
        signalled = time.monotonic()
        os.killpg(process.pid, signal.SIGINT)
        _, err = process.communicate(timeout=30)
        took = time.monotonic() - signalled
    finally:
        process.kill()
    assert process.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted" in err and "finished studies: none" in err and "rerun" in err, err
    assert took < 3.0 + 10.0, took  # the watchdog's grace, then the second process's stop
    assert not _all_gone(children, 10.0), "a child process outlived the interrupted reproduce"
    assert not _stray(tmp_path)


def test_forced_exit_cleanups_run_while_registered_and_failures_are_skipped():
    from octoarm.io.errors import cleanup_on_forced_exit, run_forced_exit_cleanups

    calls = []

    def broken():
        raise RuntimeError("broken")

    with cleanup_on_forced_exit(lambda: calls.append("outer") or "outer note"):
        with cleanup_on_forced_exit(broken), cleanup_on_forced_exit(lambda: calls.append("inner")):
            assert run_forced_exit_cleanups() == ["outer note"]  # newest first, broken skipped
        assert calls == ["inner", "outer"]
    assert run_forced_exit_cleanups() == [] and calls == ["inner", "outer"]


def _running(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for a reaper does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _command_line(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


def test_a_killed_main_process_leaves_no_child_process(tmp_path):
    # reproduce's second process and multiprocessing's resource tracker both end when the
    # main process is killed (SIGKILL: it runs no cleanup)
    script = (
        "import os, sys, time\n"
        "from octoarm.experiments.reproduce import second_process_pool\n"
        "pool = second_process_pool()\n"
        "print(pool.submit(os.getpid).result(), flush=True)\n"
        "time.sleep(300)\n"
    )
    main_process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                                    text=True, env=_env())
    try:
        worker = int(main_process.stdout.readline())
        children = _descendants(main_process.pid)
        assert worker in children
        if sys.platform == "linux":
            assert any("resource_tracker" in _command_line(c) for c in children), children
        main_process.send_signal(signal.SIGKILL)
        main_process.wait(timeout=30)
        left = _all_gone(children, 10.0)
        assert not left, f"{left} outlived the killed main process"
    finally:
        main_process.kill()


# --------------------------------------------------------------------------- library inputs


def _tiny_model():
    import jax.numpy as jnp

    from octoarm.model.params import tapered_arm
    from octoarm.model.posture import ArmState, straight_state
    from octoarm.stiffness.interface import OctopusArmModel

    params = tapered_arm(n_segments=3, length_m=0.06, width_base_m=0.01, width_tip_m=0.004)
    state = straight_state(params)
    states = ArmState(jnp.stack([state.positions] * 2), jnp.stack([state.velocities] * 2))
    return OctopusArmModel(params), states, jnp.full((2, 10), 0.3, dtype=jnp.float64)


@pytest.mark.parametrize("case", ["above 1", "negative", "nan", "one row for two states"])
def test_measure_stiffness_validates_its_inputs(case):
    import jax.numpy as jnp

    from octoarm.stiffness.probe import measure_stiffness

    model, states, activations = _tiny_model()
    expected = {"above 1": "1.5", "negative": "-0.1", "nan": "nan",
                "one row for two states": "one activation row per state"}[case]
    if case == "above 1":
        activations = activations.at[1, 4].set(1.5)
    elif case == "negative":
        activations = activations.at[0, 0].set(-0.1)
    elif case == "nan":
        activations = activations.at[0, 0].set(jnp.nan)
    else:
        activations = activations[:1]
    with pytest.raises(ValueError, match=expected):
        measure_stiffness(model, states, activations, [1], progress=False)


@pytest.mark.parametrize("value", [True, 2.0, 0, "3"])
def test_tapered_arm_refuses_a_non_integer_count(value):
    from octoarm.model.params import tapered_arm

    with pytest.raises(ValueError, match="n_segments"):
        tapered_arm(n_segments=value)


def test_a_bent_radius_inside_the_width_between_boundaries_is_refused():
    from octoarm.model.params import tapered_arm
    from octoarm.model.posture import BentPosture, bent_state

    params = tapered_arm(n_segments=3, length_m=0.06, width_base_m=0.01, width_tip_m=0.004)
    # The arc [0.02, 0.0216] m holds no boundary (they are at 0, 0.02, 0.04, 0.06 m) but its
    # half-width there is about 4 mm > 1 mm.
    with pytest.raises(ValueError, match="radius_m = 0.001"):
        bent_state(params, BentPosture(straight_length_m=0.0201, radius_m=0.001,
                                       bend_angle_deg=90.0))
    bent_state(params, BentPosture(straight_length_m=0.0201, radius_m=0.01, bend_angle_deg=90.0))


def test_an_interruption_inside_an_unraisable_callback_prints_nothing():
    """A signal that lands in a weakref callback or ``__del__`` is dropped silently (the
    watchdog then ends the command with its one line); any other unraisable error is passed on."""
    from types import SimpleNamespace

    from octoarm.cli import Interrupted, _quiet_interrupts

    seen = []
    hook = _quiet_interrupts(seen.append)
    for exc_type in (KeyboardInterrupt, Interrupted):
        hook(SimpleNamespace(exc_type=exc_type, exc_value=exc_type(), object=None))
    assert seen == []
    other = SimpleNamespace(exc_type=ValueError, exc_value=ValueError("x"), object=None)
    hook(other)
    assert seen == [other]
