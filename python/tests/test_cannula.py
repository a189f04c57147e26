"""`import cannula` against the CLI and against clients that are not ours.

Run by tests/cli/python.rs (the README's test command) after it builds the
wheel with maturin and installs it into the interoperability venv; the CLI
binary is $CANNULA_BIN. Each check compares the module with something
independent of it: the CLI's Parquet read by polars, the CLI's `fk --json`,
the arc model of tests/interop/arcs.py (homogeneous transforms, not our POE),
the CLI's error messages.
"""
import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import polars as pl
import pytest

import cannula

REPO = Path(__file__).resolve().parents[2]
INTEROP = REPO / "tests" / "interop"
sys.path.insert(0, str(INTEROP))
from arcs import arm_angle, tip as arc_tip  # noqa: E402

BIN = os.environ.get("CANNULA_BIN", str(REPO / "target" / "release" / "cannula"))

FOREIGN = [
    "--joints-topic", "/robot/joint_states", "--tip-topic", "/em/tip", "--arm", "2", "--align", "rigid",
] + [a for j in ("insertion", "rotation", "proximal", "distal") for a in ("--joint-name", f"{j}=arm2_{j}_joint")]
FOREIGN_KW = dict(
    joints_topic="/robot/joint_states",
    tip_topic="/em/tip",
    arm=2,
    align="rigid",
    joint_names={j: f"arm2_{j}_joint" for j in ("insertion", "rotation", "proximal", "distal")},
)


def cli(*args, check=True):
    o = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True)
    if check and o.returncode != 0:
        raise AssertionError(f"cannula {' '.join(map(str, args))}: exit {o.returncode}\n{o.stderr}")
    return o


@pytest.fixture(scope="session")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    combined = d / "combined.mcap"
    cli("record", "--protocol", "combined", "--seed", "2", "--start-time", "1767225600", "--out", combined)
    archive = d / "archive"
    archive.mkdir()
    for seed, proto in [(1, "fk-distal"), (2, "fk-insertion"), (3, "fk-distal")]:
        cli("record", "--protocol", proto, "--seed", seed, "--start-time", "1767225600",
            "--out", archive / f"{proto}-{seed}.mcap")
    foreign = d / "foreign.mcap"
    subprocess.run([sys.executable, INTEROP / "foreign_log.py", foreign, d / "expected.json"], check=True)
    return {"combined": combined, "archive": archive, "foreign": foreign, "dir": d}


def parquet_of(tmp, *args):
    out = tmp / f"t{len(list(tmp.iterdir()))}.parquet"
    cli("errors", *args, "--format", "parquet", "--out", out)
    return pl.read_parquet(out)


@pytest.mark.parametrize("which", ["combined", "archive", "foreign"])
def test_errors_equals_the_clis_parquet(logs, tmp_path, which):
    path = logs[which]
    flags, kw = (FOREIGN, FOREIGN_KW) if which == "foreign" else ([], {})
    ours = cannula.errors(path, **kw)
    theirs = parquet_of(tmp_path, path, *flags)
    assert ours.columns == theirs.columns
    # The dtypes are those of the CLI's file (arrow-rs's Parquet writer).
    assert ours.schema == theirs.schema, f"{ours.schema}\n{theirs.schema}"
    assert ours.shape == theirs.shape and ours.shape[0] > 0
    assert ours.equals(theirs), f"{ours}\n{theirs}"


def test_errors_by_log_and_a_list_of_paths(logs, tmp_path):
    paths = sorted(logs["archive"].glob("*.mcap"))
    ours = cannula.errors([str(p) for p in paths], by="log", joints="measured")
    theirs = parquet_of(tmp_path, *paths, "--by", "log", "--joints", "measured")
    assert set(ours["segment"]) == {"all"}
    assert ours.equals(theirs)


def test_fk_equals_the_clis_fk_on_1000_random_poses():
    """334 random poses within the limits on each arm, each against `cannula fk
    --json` (the joints given in mm and degrees, as a person gives them)."""
    robot = cannula.Robot.load()
    rng = np.random.default_rng(7)
    for arm in (1, 2, 3):
        lo, hi = np.array(robot.joint_limits(arm)).T
        q = rng.uniform(lo, hi, size=(1000 // 3 + 1, len(lo)))
        poses = robot.fk(arm, q)
        assert poses.shape == (len(q), 4, 4)
        names = robot.joint_names(arm)
        for row, pose in zip(q, poses):
            flags = []
            for name, v in zip(names, row):
                value = float(v) * 1e3 if name == "insertion" else math.degrees(float(v))
                flags += ["--joint", f"{name}={value!r}"]
            j = json.loads(cli("fk", "--arm", arm, "--json", *flags).stdout)
            p_m = np.array(j["position_mm"]) * 1e-3
            assert np.abs(pose[:3, 3] - p_m).max() <= 1e-12, (arm, row, pose[:3, 3], p_m)
            assert np.abs(pose[:3, :3] - np.array(j["rotation"])).max() <= 1e-12


def test_fk_agrees_with_the_arc_model():
    """The arc model (homogeneous transforms, tests/interop/arcs.py) is a
    second implementation of the paper's kinematics."""
    robot = cannula.Robot.load()
    rng = np.random.default_rng(11)
    for arm in (1, 2):
        lo, hi = np.array(robot.joint_limits(arm)).T
        q = rng.uniform(lo, hi, size=(200, 4))
        poses = robot.fk(arm, q)
        for row, pose in zip(q, poses):
            expected = arc_tip(arm_angle(arm), *row)
            assert np.abs(pose - expected).max() < 1e-9, (arm, row, pose, expected)


def test_ik_reaches_the_arc_models_points():
    robot = cannula.Robot.load()
    rng = np.random.default_rng(3)
    for arm in (1, 2):
        lo, hi = np.array(robot.joint_limits(arm)).T
        for row in rng.uniform(lo, hi, size=(25, 4)):
            target = arc_tip(arm_angle(arm), *row)[:3, 3]
            s = robot.ik(arm, target.tolist())
            assert s["reached"], (arm, row, s)
            q = np.array(s["q"])
            assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
            reached = arc_tip(arm_angle(arm), *q)[:3, 3]
            assert np.linalg.norm(reached - target) < 1e-6, (arm, row, s)


def cli_message(*args):
    o = cli(*args, check=False)
    assert o.returncode != 0
    return o.stderr


def test_bad_inputs_raise_with_the_clis_message(tmp_path, logs):
    with pytest.raises(FileNotFoundError):
        cannula.errors(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    with pytest.raises(ValueError, match="is not an MCAP file"):
        cannula.errors(text)
    assert "is not an MCAP file" in cli_message("errors", text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="is empty"):
        cannula.errors(empty)
    nothing = tmp_path / "nothing"
    nothing.mkdir()
    with pytest.raises(ValueError, match="holds no .mcap logs"):
        cannula.errors(nothing)
    assert "holds no .mcap logs" in cli_message("errors", nothing)
    with pytest.raises(ValueError, match="align"):
        cannula.errors(logs["combined"], align="sideways")
    robot = tmp_path / "bad.toml"
    robot.write_text("name = 3\n")
    with pytest.raises(ValueError) as e:
        cannula.Robot.load(robot)
    cli_says = cli_message("fk", "--arm", "1", "--robot", robot)
    assert str(e.value).split(": ", 1)[1].splitlines()[0] in cli_says, (str(e.value), cli_says)
    with pytest.raises(ValueError, match="outside its limits"):
        cannula.Robot.load().fk(1, np.full((2, 4), 10.0))
    # The first bad row is named, though the rows are checked on many threads.
    q = np.zeros((20000, 4))
    q[[19000, 9000, 5000], 3] = 10.0
    with pytest.raises(ValueError, match=r"^q\[5000\]: .*outside its limits"):
        cannula.Robot.load().fk(1, q)
    with pytest.raises(ValueError, match="columns"):
        cannula.Robot.load().fk(1, np.zeros((2, 3)))


def test_a_cut_log_warns_what_was_lost_and_gives_what_was_read(tmp_path, logs):
    data = logs["combined"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        df = cannula.errors(cut)
    assert df.shape[0] > 0
    said = " ".join(str(w.message) for w in caught)
    assert "cut off or damaged" in said, said
    assert "cut off or damaged" in cli("errors", cut, check=False).stderr


def test_read_gives_the_logs_streams_in_si(logs):
    """Against mcap-ros2-support (not our reader) for the joints, and
    against errors() for the associated model tip."""
    from mcap_ros2.reader import read_ros2_messages

    frames = cannula.read(logs["combined"])
    assert {"commanded", "measured", "tip", "model"} <= set(frames)
    assert "desired" not in frames  # not a compensated run
    commanded = frames["commanded"]
    assert commanded.columns == ["t_s", "insertion_m", "rotation_rad", "proximal_rad", "distal_rad"]
    theirs = [
        list(m.ros_msg.position[:4])
        for m in read_ros2_messages(str(logs["combined"]), topics=["/cannula/joints/commanded"])
    ]
    assert np.array_equal(commanded.drop("t_s").to_numpy(), np.array(theirs))
    assert np.all(np.diff(commanded["t_s"].to_numpy()) > 0)
    model = frames["model"]
    err = model.select("error_x_m", "error_y_m", "error_z_m").to_numpy()
    tracked = model.select("tracked_x_m", "tracked_y_m", "tracked_z_m").to_numpy()
    modelled = model.select("model_x_m", "model_y_m", "model_z_m").to_numpy()
    assert np.abs(err - (tracked - modelled)).max() < 1e-15
    rows = cannula.errors(logs["combined"], by="log")
    norm = rows.filter((pl.col("kind") == "tip") & (pl.col("axis") == "norm"))["rmse"][0]
    ours = np.sqrt(np.mean(np.sum(err**2, axis=1))) * 1e3
    assert abs(ours - norm) < 1e-9 * norm, (ours, norm)
    tip = frames["tip"]
    assert tip.columns == ["t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
    q = tip.select("qx", "qy", "qz", "qw").to_numpy()
    assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 1e-9


def test_read_of_a_foreign_log_has_its_one_joint_stream(logs):
    kw = {k: v for k, v in FOREIGN_KW.items()}
    frames = cannula.read(logs["foreign"], **kw)
    assert set(frames) == {"commanded", "tip", "model"}
    assert frames["model"].shape[0] > 1000


def test_calibrate_gives_the_clis_parameters(logs, tmp_path):
    log = logs["archive"] / "fk-distal-1.mcap"
    cal = cannula.calibrate(log, fit=["lag", "static"], hysteresis="play")
    out = tmp_path / "cli.toml"
    j = json.loads(cli("calibrate", log, "--fit", "lag,static", "--hysteresis", "play", "--json", "--out", out).stdout)
    ours = {r["name"]: r for r in cal.parameters.iter_rows(named=True)}
    theirs = cannula.Calibration.load(out).parameters
    assert ours.keys() == {r["name"] for r in theirs.iter_rows(named=True)}
    for r in theirs.iter_rows(named=True):
        o = ours[r["name"]]
        assert o["status"] == r["status"], r["name"]
        assert abs(o["value"] - r["value"]) <= 1e-9 * max(1.0, abs(r["value"])), (r, o)
    assert abs(cal.train["norm_mm"][1] - j["train"]["after"]["norm_mm"]) < 1e-9
    assert cal.train.schema["samples"] == pl.UInt64 and cal.train["samples"][0] > 0
    # A parameter the logs do not fix has no std: a null, not NaN.
    assert cal.parameters.schema["std"] == pl.Float64
    unfixed = sum(1 for r in j["parameters"] if r["std"] is None)
    assert unfixed > 0 and cal.parameters["std"].null_count() == unfixed
    saved = tmp_path / "ours.toml"
    cal.save(saved)
    assert cannula.Calibration.load(saved).parameters.equals(cal.parameters)
    # The saved calibration gives errors() the CLI's calibrated rows.
    assert cannula.errors(log, calibration=saved).equals(parquet_of(tmp_path, log, "--calibration", saved))


def test_a_calibration_worse_than_nominal_warns_and_is_not_saved(logs, tmp_path):
    """Fitted on the default twin, held out on the twin without mechanical
    errors (its nominal model is the truth), as tests/hostile-inputs.md."""
    ideal = tmp_path / "ideal.mcap"
    cli("record", "--protocol", "fk-distal", "--seed", "2", "--twin-config",
        REPO / "fixtures" / "twin" / "ideal-mechanics.toml", "--out", ideal)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = cannula.calibrate(logs["archive"] / "fk-distal-1.mcap", validate=ideal)
    said = " ".join(str(w.message) for w in caught)
    assert "fits the held-out logs worse than the nominal one" in said, said
    assert cal.worse_than_nominal is not None and "WORSE" in repr(cal)
    with pytest.raises(ValueError, match="wrote no calibration"):
        cal.save(tmp_path / "refused.toml")
    assert not (tmp_path / "refused.toml").exists()
    cal.save(tmp_path / "forced.toml", force=True)
    assert cannula.Calibration.load(tmp_path / "forced.toml").validate["norm_mm"][1] > cal.validate["norm_mm"][0]


def test_record_twin_writes_what_the_cli_records(tmp_path):
    ours, theirs = tmp_path / "ours.mcap", tmp_path / "theirs.mcap"
    counts = cannula.record_twin("fk-distal", ours, seed=3, start_time=1767225600)
    cli("record", "--protocol", "fk-distal", "--seed", "3", "--start-time", "1767225600", "--out", theirs)
    assert counts["/cannula/joints/commanded"] > 1000
    assert cannula.errors(ours).equals(cannula.errors(theirs).with_columns(pl.lit("ours.mcap").alias("log")))
    with pytest.raises(ValueError, match="exists"):
        cannula.record_twin("fk-distal", ours)
    with pytest.raises(ValueError, match="no-such-protocol"):
        cannula.record_twin("no-such-protocol", tmp_path / "x.mcap")


def test_command_for_gives_the_commands_the_cli_records(tmp_path):
    """A compensated recording made by the CLI, read with mcap-ros2-support:
    command_for() of its desired joints gives its commanded joints. The
    fixture's lag is set to a whole number of the 10 ms samples (motor_tau_s
    0, lag_s 40 ms), so that the stream looked ahead to is the protocol's
    own values and the two agree to rounding."""
    from mcap_ros2.reader import read_ros2_messages

    text = (REPO / "fixtures" / "calibrations" / "three-arm-tool-identify.toml").read_text()
    assert "value = 0.035226025674885364" in text
    cal_path = tmp_path / "cal.toml"
    cal_path.write_text(text.replace("value = 0.035226025674885364", "value = 0.0"))
    log = tmp_path / "compensated.mcap"
    cli("record", "--protocol", "fk-distal", "--calibration", cal_path, "--out", log)

    def stream(topic):
        rows = [(m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec, list(m.ros_msg.position[:4]))
                for m in read_ros2_messages(str(log), topics=[topic])]
        return np.array([t for t, _ in rows]), np.array([q for _, q in rows])

    t_ns, desired = stream("/cannula/joints/desired")
    t2_ns, commanded = stream("/cannula/joints/commanded")
    assert np.array_equal(t_ns, t2_ns) and len(t_ns) > 1000
    cal = cannula.Calibration.load(cal_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = cal.command_for((t_ns - t_ns[0]) * 1e-9, desired)
    assert ours.shape == commanded.shape
    # Equal to rounding, but for the odd sample: a time computed as (stamp -
    # first) * 1e-9 here and as step / rate in the twin differs by an ulp,
    # and where a play reverses, the command found by bisection for it moves
    # by up to 1.4e-7 rad (1 of the 17,001 samples).
    diff = np.abs(ours - commanded).max(axis=1)
    assert diff.max() < 1e-6, diff.max()
    assert np.count_nonzero(diff > 1e-9) <= len(diff) // 1000, np.nonzero(diff > 1e-9)
    assert np.abs(commanded - desired).max() > 1e-3  # the compensation acts
    with pytest.raises(ValueError, match="t_s has 3 samples and q 2 rows"):
        cal.command_for(np.array([0.0, 0.01, 0.02]), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="sample 0: 3 desired joints, but arm 1 has 4"):
        cal.command_for(np.array([0.0, 0.01]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not after the one before"):
        cal.command_for(np.array([0.0, 0.0]), np.zeros((2, 4)))
    other = cannula.Robot.load(REPO / "fixtures" / "robots" / "two-dof-notched-tool.toml")
    with pytest.raises(ValueError, match="three-arm-tool"):
        cal.command_for(np.array([0.0]), np.zeros((1, 4)), robot=other)


@contextlib.contextmanager
def _python_handles_sigint():
    """A process started in the background by a non-interactive shell (a CI
    runner's `cmd &`) inherits SIGINT ignored, and then `interrupt_main` does
    nothing: Python's own handler, as an interactive start installs it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_stops_a_fit_at_once_and_raises_keyboardinterrupt(logs):
    """The kernel's interrupt is SIGINT; `_thread.interrupt_main` raises it
    as a signal would. Had the fit not stopped, KeyboardInterrupt would
    still come, but only after the whole fit: the time tells them apart."""
    import _thread
    import threading
    import time

    log = logs["archive"] / "fk-distal-1.mcap"
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cannula.calibrate(log, progress=False)
    whole = time.monotonic() - t0
    with _python_handles_sigint():
        timer = threading.Timer(0.2, _thread.interrupt_main)
        timer.start()
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            cannula.calibrate(log, progress=False)
        stopped = time.monotonic() - t0
        timer.join()
    assert whole > 1.0, whole  # long enough to tell apart
    assert stopped < 0.2 + 0.25 * whole, (stopped, whole)
    # The module is usable after it.
    assert cannula.errors(log).shape[0] > 0


def test_an_archives_errors_show_a_progress_bar(logs, capsys):
    rows = cannula.errors(logs["archive"], by="log")
    bar = capsys.readouterr().err
    assert "errors" in bar and "3/3" in bar, bar
    assert rows.shape[0] > 0
    cannula.errors(logs["archive"], by="log", progress=False)
    cannula.errors(logs["combined"])
    assert capsys.readouterr().err == ""  # no bar unasked, nor for one log


def test_the_notebook_runs_top_to_bottom(tmp_path):
    """docs/notebook.ipynb in a real Jupyter kernel (nbclient, ipykernel),
    in a scratch directory; it ships with its outputs stripped."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(REPO / "docs" / "notebook.ipynb", as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, "outputs not stripped"
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure drawn"
