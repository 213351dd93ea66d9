"""Sensitivity sweeps: grammar, scenario variation, local and Dask runs, interrupt + resume."""

from __future__ import annotations

import contextlib
import csv
import json
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from planner import scenario
from planner.lab import sweep, sweep_cli
from tests.support.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
SARASOTA = ROOT / "configs" / "sarasota.yaml"


@pytest.fixture(scope="module")
def base() -> scenario.Scenario:
    return scenario.load(SARASOTA)


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# Grammar ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "values"),
    [
        ("drone.speed=2,5,10,15,20", (2.0, 5.0, 10.0, 15.0, 20.0)),
        ("drone.speed=2:20:4", (2.0, 8.0, 14.0, 20.0)),
        ("team.drones=1,2", (1, 2)),
        ("team.ground=3:6", (3, 4, 5, 6)),
        ("staging_distance=250:1500:6", (250.0, 500.0, 750.0, 1000.0, 1250.0, 1500.0)),
        ("plume.sigma=5x60,10x120,20x240", ((5.0, 60.0), (10.0, 120.0), (20.0, 240.0))),
    ],
)
def test_grammar_parses_the_papers_studies(text, values):
    axis = sweep.parse_vary(text)
    assert axis.name == text.split("=")[0]
    assert axis.values == values


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("drone.speed=2,fast", "--vary drone.speed: 'fast' is not a number"),
        ("drone.speed=0,5", "--vary drone.speed: value 0 must be > 0"),
        ("drone.speed=2:20", "--vary drone.speed: range '2:20' must be start:stop:count"),
        ("drone.speed=2,,5", "--vary drone.speed: empty value"),
        ("team.ground=6:3", "--vary team.ground: range '6:3' is empty"),
        ("team.drones=1.5", "--vary team.drones: '1.5' is not an integer"),
        ("team.drones=-1", "--vary team.drones: value -1 must be >= 0"),
        ("plume.sigma=10", "--vary plume.sigma: '10' must be SIGMA_XxSIGMA_Y"),
        ("plume.sigma=10x0", "--vary plume.sigma: value 10x0 must be > 0"),
        ("staging_distance=250:1500:0", "--vary staging_distance: count in"),
        ("staging_distance=1e12", "--vary staging_distance: value 1000000000000 must be <= "
                                  "20000 (metres from the spill)"),
        ("staging_distance=250:20001:3", "--vary staging_distance: value 20001 must be <= "),
        ("wind.k=1,2", "--vary wind.k: unknown parameter"),
        ("drone.speed", "expected NAME=VALUES"),
        ("drone.speed=5,5", "--vary drone.speed: repeated value"),
    ],
)
def test_grammar_rejects_bad_strings_naming_the_parameter(text, message):
    with pytest.raises(sweep.SweepError) as err:
        sweep.parse_vary(text)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_vary_on_the_command_line_is_exit_2_with_one_line(capsys, tmp_path):
    code = sweep_cli.main(["--scenario", str(SARASOTA), "--vary", "drone.speed=2,x",
                           "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip() == "planner sweep: --vary drone.speed: 'x' is not a number"
    assert not (tmp_path / "s").exists()


def test_missing_scenario_is_exit_2(capsys, tmp_path):
    code = sweep_cli.main(["--scenario", str(tmp_path / "nope.yaml"), "--vary",
                           "drone.speed=2"])
    assert code == 2
    assert "no such file" in capsys.readouterr().err


def test_grid_is_the_product_times_strategies():
    axes = sweep.parse_axes(["drone.speed=2,5", "team.ground=3:5"])
    runs = sweep.plan_runs(axes, ["ground-only", "two-layer"])
    assert len(runs) == 2 * 3 * 2
    assert len({r.key for r in runs}) == len(runs)
    assert runs[0].key == "drone.speed=2;team.ground=3;strategy=ground-only"
    with pytest.raises(sweep.SweepError, match="--vary drone.speed: given more than once"):
        sweep.parse_axes(["drone.speed=2", "drone.speed=5"])


# Scenario variation ----------------------------------------------------------------------


def test_drone_speed_sets_every_drones_speed(base):
    varied = sweep.vary_scenario(base, {"drone.speed": 7.5})
    assert [d.speed_mps for d in varied.drones] == [7.5]
    assert [a.speed_mps for a in varied.ground_agents] == [a.speed_mps for a in
                                                           base.ground_agents]


def test_staging_distance_bound_is_inclusive(base):
    assert sweep.parse_vary("staging_distance=20000").values == (sweep.MAX_STAGING_DISTANCE_M,)
    varied = sweep.vary_scenario(base, {"staging_distance": sweep.MAX_STAGING_DISTANCE_M})
    assert varied.region.xmax - varied.region.xmin < 2 * sweep.MAX_STAGING_DISTANCE_M


@pytest.mark.parametrize("distance", [250.0, 515.0, 1500.0])
def test_staging_distance_moves_staging_along_the_ray(base, distance):
    varied = sweep.vary_scenario(base, {"staging_distance": distance})
    spill = np.array(base.importance.spill)
    new, old = np.array(varied.staging), np.array(base.staging)
    assert np.hypot(*(new - spill)) == pytest.approx(distance)
    # Same direction from the spill as the original staging point.
    cos = np.dot(new - spill, old - spill) / (np.hypot(*(new - spill)) * np.hypot(*(old - spill)))
    assert cos == pytest.approx(1.0)
    assert varied.region.contains(varied.staging)
    # Q only ever grows, and only as much as the staging point needs.
    b, v = base.region, varied.region
    assert v.xmin <= b.xmin and v.ymin <= b.ymin and v.xmax >= b.xmax and v.ymax >= b.ymax
    if base.region.contains(tuple(new)):
        assert v.bounds == b.bounds
    else:
        assert min(abs(new[0] - v.xmin), abs(new[1] - v.ymin)) == pytest.approx(
            sweep.STAGING_MARGIN_M)


def test_team_drones_keeps_the_team_size(base):
    two = sweep.vary_scenario(base, {"team.drones": 2})
    assert [d.id for d in two.drones] == ["drone-1", "drone-2"]
    assert len(two.ground_agents) == 2  # the paper's two drones and two ground robots
    assert [two.sysid_of(d) for d in two.drones] == [1, 2]
    assert [two.payload_id(d) for d in two.drones] == ["sensor-1", "sensor-2"]
    one = sweep.vary_scenario(base, {"team.drones": 1})
    assert len(one.drones) == 1 and len(one.ground_agents) == 3


def test_team_ground_sets_the_number_of_ground_agents(base):
    six = sweep.vary_scenario(base, {"team.ground": 6})
    assert [a.id for a in six.ground_agents] == [f"ugv-{i}" for i in range(1, 7)]
    assert len(six.drones) == 1
    both = sweep.vary_scenario(base, {"team.drones": 2, "team.ground": 5})
    assert (len(both.drones), len(both.ground_agents)) == (2, 5)


def test_plume_sigma_sets_both_axes(base):
    varied = sweep.vary_scenario(base, {"plume.sigma": (20.0, 240.0)}, t_final_s=30.0)
    assert (varied.importance.sigma_x, varied.importance.sigma_y) == (20.0, 240.0)
    assert varied.control.t_final_s == 30.0
    assert base.importance.sigma_x == 10.0  # the base is untouched


@pytest.mark.parametrize("strategy", ["two-layer", "standard"])
def test_no_drones_with_a_drone_strategy_is_rejected(base, strategy):
    specs = sweep.plan_runs(sweep.parse_axes(["team.drones=0,1"]), ["ground-only", strategy])
    with pytest.raises(sweep.SweepError) as err:
        sweep.validate_runs(base, specs)
    message = str(err.value)
    assert message.startswith(f"--vary team.drones=0: strategy {strategy} needs at least one "
                              "drone")
    assert "\n" not in message
    # Ground-only is the no-drone baseline, and one drone is a real run of either strategy.
    sweep.validate_runs(base, [s for s in specs if dict(s.assignment)["team.drones"] == 1
                               or s.strategy == "ground-only"])


def test_no_drone_run_given_directly_is_an_error_row(base):
    spec = sweep.RunSpec((("team.drones", 0),), "two-layer", 1.0)
    row = sweep.execute_run(base.model_dump(mode="json"), spec)
    assert row["error"].startswith("SweepError: --vary team.drones=0: strategy two-layer")
    assert row["time_to_18_5_s"] is None


def test_no_drones_on_the_command_line_is_exit_2_before_any_run(capsys, tmp_path):
    out = tmp_path / "s"
    code = sweep_cli.main(["--scenario", str(SARASOTA), "--vary", "team.drones=0,1",
                           "--strategy", "two-layer", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "strategy two-layer needs at least one drone" in err
    assert not out.exists()


# Running ---------------------------------------------------------------------------------


@pytest.mark.extended
def test_local_sweep_on_a_tiny_grid(tmp_path):
    # In a subprocess, as users run it: the workers fork from a process with no threads
    # (a pytest-xdist worker has some).
    out = tmp_path / "sweep"
    done = subprocess.run([
        sys.executable, "-m", "planner.lab.sweep_cli",
        "--scenario", str(SARASOTA), "--vary", "drone.speed=10,15",
        "--strategy", "two-layer", "--strategy", "ground-only",
        "--t-final", "60", "--workers", "2", "--out", str(out),
    ], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert "on 2 local worker(s)" in done.stderr
    rows = read_jsonl(out / "results.jsonl")
    assert len(rows) == 4 and not any(r["error"] for r in rows)
    by = {(r["drone.speed"], r["strategy"]): r for r in rows}
    # A faster drone reaches its drop point sooner; ground-only never drops.
    assert by[("15", "two-layer")]["drop_time_s"] < by[("10", "two-layer")]["drop_time_s"]
    assert by[("10", "ground-only")]["drop_time_s"] is None
    assert by[("15", "two-layer")]["max_speed_by_agent"]["drone-1"] == pytest.approx(15.0)
    with (out / "results.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 4
    assert set(sweep.METRIC_COLUMNS) <= set(table[0])
    assert (out / "sweep_drone_speed.png").stat().st_size > 15_000
    summary = (out / "summary.md").read_text()
    assert summary.count("| two-layer |") == 2 and summary.count("| ground-only |") == 2


def test_existing_results_need_resume(tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "results.jsonl").write_text('{"key": "x"}\n')
    code = sweep_cli.main(["--scenario", str(SARASOTA), "--vary", "drone.speed=5",
                           "--out", str(out)])
    assert code == 2
    assert "pass --resume" in capsys.readouterr().err


def test_only_jsonl_rows_are_results(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    # What a sweep that stopped before its first run left: a header-only CSV, an empty JSONL.
    (out / "results.csv").write_text("key,drone.speed,strategy\n")
    (out / "results.jsonl").write_text("")
    store = sweep.ResultStore(out, ["drone.speed"], resume=False)
    assert store.rows == []
    (out / "results.jsonl").write_text('{"key": "k1", "error": ""}\n')
    with pytest.raises(sweep.SweepError, match="holds results already; pass --resume"):
        sweep.ResultStore(out, ["drone.speed"], resume=False)
    (out / "results.jsonl").write_text('{"key": "k1", "err')  # a kill in the first write
    assert sweep.ResultStore(out, ["drone.speed"], resume=False).rows == []



def test_failed_dask_start_leaves_out_untouched_and_blocks_nothing(tmp_path, capsys):
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{free_port()}"
    out = tmp_path / "x"
    argv = ["--scenario", str(SARASOTA), "--vary", "drone.speed=5", "--strategy", "two-layer",
            "--dask", address, "--out", str(out), "--t-final", "5"]
    for _ in range(2):  # the second attempt fails the same way, not on "holds results"
        assert sweep_cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.strip().startswith(f"planner sweep: --dask {address}: cannot reach")
        assert not out.exists()


# Starting a LocalCluster (scheduler + one worker process) takes a few seconds.
@pytest.mark.extended
@pytest.mark.timeout(120)
def test_dask_local_cluster_sweep(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=True, host="127.0.0.1",
        dashboard_address="127.0.0.1:0", scheduler_port=0, worker_dashboard_address=None,
    ) as cluster:
        code = sweep_cli.main([
            "--scenario", str(SARASOTA), "--vary", "team.ground=3:4",
            "--strategy", "two-layer", "--t-final", "40", "--dask", cluster.scheduler_address,
            "--out", str(out), "--no-figures",
        ])
    assert code == 0, capsys.readouterr().err
    rows = read_jsonl(out / "results.jsonl")
    assert sorted(r["team.ground"] for r in rows) == ["3", "4"]
    assert all(r["error"] == "" and r["time_to_50_s"] is not None for r in rows)


def test_unreachable_dask_scheduler_is_a_user_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    port = free_port()
    code = sweep_cli.main([
        "--scenario", str(SARASOTA), "--vary", "drone.speed=5", "--strategy", "two-layer",
        "--dask", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "x"), "--t-final", "5",
    ])
    assert code == 2
    assert f"--dask tcp://127.0.0.1:{port}: cannot reach the scheduler" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("garbage", "--dask garbage: not a scheduler address (missing port number"),
        ("tcp://127.0.0.1:abc", "--dask tcp://127.0.0.1:abc: not a scheduler address"),
        ("tcp://127.0.0.1:0", "--dask tcp://127.0.0.1:0: port 0 is out of range"),
    ],
)
def test_malformed_dask_address_is_a_user_error(tmp_path, capsys, address, message):
    pytest.importorskip("distributed")
    code = sweep_cli.main(["--scenario", str(SARASOTA), "--vary", "drone.speed=5",
                           "--strategy", "two-layer", "--dask", address,
                           "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"planner sweep: {message}")
    assert not (tmp_path / "x").exists()


@contextlib.contextmanager
def not_a_scheduler(greeting: bytes | None):
    """A loopback TCP service that is no Dask scheduler: it sends `greeting` to each client
    and holds the connection open; with None it never accepts, so it stays silent."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.05)
    stop = threading.Event()
    conns: list[socket.socket] = []

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            conns.append(conn)
            with contextlib.suppress(OSError):
                conn.sendall(greeting)

    thread = threading.Thread(target=serve, daemon=True)
    if greeting is not None:
        thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(timeout=5)
        for conn in conns:
            conn.close()
        server.close()


# Each case fails within the probe's 3 s; the timeout bounds a probe that would wait on.
@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    ("greeting", "reason"),
    [
        (None, "nothing heard within 3 s"),
        # An SSH banner read as a frame length asks for 2.8 EiB.
        (b"SSH-2.0-OpenSSH_9.6\r\n", "its first frame announces 3256153323631825747 bytes"),
        (struct.pack("Q", 8 * 2**30), "its first frame announces 8589934592 bytes"),
        # A small first frame whose header announces a 1 TiB frame to follow.
        (struct.pack("3Q", 16, 1, 2**40), "its first frame is not a Dask handshake"),
    ],
)
def test_dask_address_of_another_service_fails_fast(tmp_path, capsys, greeting, reason):
    pytest.importorskip("distributed")
    with not_a_scheduler(greeting) as address:
        code = sweep_cli.main(["--scenario", str(SARASOTA), "--vary", "drone.speed=5",
                               "--strategy", "two-layer", "--dask", address,
                               "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2
    assert err == f"planner sweep: --dask {address}: no Dask scheduler answers there ({reason})\n"
    assert not (tmp_path / "x").exists()


def _out_cases() -> list:
    cases = ["a-file", "a-file/sub"]
    if Path("/proc/self").is_dir():
        cases.append("/proc/sweep-out")
    return cases


@pytest.mark.parametrize("out", _out_cases())
def test_out_that_cannot_be_written_is_a_user_error(tmp_path, capsys, out):
    from planner.lab import cli

    (tmp_path / "a-file").write_text("not a folder\n")
    target = out if out.startswith("/") else str(tmp_path / out)
    code = cli.main(["sweep", "--scenario", str(SARASOTA), "--vary", "drone.speed=5",
                     "--strategy", "two-layer", "--out", target])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1
    assert err.startswith(f"planner sweep: --out {target}: cannot write there: ")


# Two sweep subprocesses (20 runs of 150 s in all): several seconds.
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_interrupted_sweep_resumes_and_skips_done_runs(tmp_path):
    out = tmp_path / "resume"
    args = [
        sys.executable, "-m", "planner.lab.sweep_cli", "--scenario", str(SARASOTA),
        "--vary", "drone.speed=2:20:10", "--strategy", "two-layer", "--strategy", "standard",
        "--t-final", "150", "--workers", "1", "--out", str(out), "--no-figures",
    ]
    proc = subprocess.Popen([*args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    jsonl = out / "results.jsonl"
    try:
        deadline = time.monotonic() + 240  # a cold numba cache compiles first
        while time.monotonic() < deadline:
            if jsonl.exists() and len(jsonl.read_text().splitlines()) >= 2:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.02)
        still_running = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
        proc.stderr.close()
    assert still_running, "the sweep finished before it could be interrupted"
    kept = read_jsonl(jsonl)
    assert 2 <= len(kept) < 20
    kept_keys = {r["key"] for r in kept}

    done = subprocess.run([*args, "--resume"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"{len(kept)} already done, {20 - len(kept)} to run" in done.stderr
    rows = read_jsonl(jsonl)
    assert len(rows) == 20 and len({r["key"] for r in rows}) == 20
    assert kept_keys <= {r["key"] for r in rows}
    # The kept rows are the very rows computed before the kill, not recomputed ones.
    by_key = {r["key"]: r for r in rows}
    for r in kept:
        assert by_key[r["key"]]["run_wall_time_s"] == r["run_wall_time_s"]
    with (out / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 20


def test_planner_cli_routes_the_sweep_subcommand(capsys, tmp_path):
    from planner.lab import cli

    code = cli.main(["sweep", "--scenario", str(SARASOTA), "--vary", "team.ground=3:x",
                     "--out", str(tmp_path / "s")])
    assert code == 2
    assert capsys.readouterr().err.strip() == (
        "planner sweep: --vary team.ground: 'x' is not an integer")


PAPER_EXPERIMENT = {
    "t_final": 30, "boundaries": [-100, 100, -50, 50], "sigma_x": 30, "sigma_y": 15,
    "mu_x": 0, "mu_y": 0, "x_i": [[-80, -40], [-80, -40], [-80, -40]],
    "agent_type": ["ground", "ground", "drone"], "vel_max": [0.5, 0.5, 5.0],
}


def test_paper_format_base_with_one_experiment(tmp_path):
    one = tmp_path / "one.json"
    one.write_text(json.dumps({"all_experiments": {"e1": PAPER_EXPERIMENT}}))
    base = sweep_cli._load_base(str(one))
    varied = sweep.vary_scenario(base, {"drone.speed": 9.0})
    assert [d.speed_mps for d in varied.drones] == [9.0]
    two = tmp_path / "two.json"
    two.write_text(json.dumps({"all_experiments": {"a": PAPER_EXPERIMENT,
                                                   "b": PAPER_EXPERIMENT}}))
    with pytest.raises(sweep.SweepError, match="holds 2 experiments \\(a, b\\)"):
        sweep_cli._load_base(str(two))
