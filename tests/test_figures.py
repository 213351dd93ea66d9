"""Figures and the animation: written, non-trivial, and drawn from recorded data only.

Two sources of records: a hand-built two-layer record (kinematics only, so the figure code is
tested apart from the simulator) and short real runs of configs/sarasota.yaml.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planner import scenario
from planner.lab import animation, figures, plotting
from planner.record import DropEvent, RunRecord
from planner.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
SARASOTA = ROOT / "configs" / "sarasota.yaml"


def two_layer_record(scenario: Scenario, t_final: float = 90.0, dt: float = 0.5) -> RunRecord:
    staging = np.array(scenario.staging, dtype=float)
    drop_at = np.array(scenario.importance.spill, dtype=float) + np.array([-5.0, 40.0])
    drone = scenario.drones[0]
    t_drop = float(np.hypot(*(drop_at - staging)) / drone.speed_mps)
    base_t = np.arange(0.0, t_final + 1e-9, dt)
    k_drop = int(np.searchsorted(base_t, t_drop))
    t = np.concatenate([base_t[:k_drop], [t_drop, t_drop], base_t[k_drop:]])
    T = len(t)
    ground = scenario.ground_agents
    ids = [drone.id, *(a.id for a in ground), scenario.payload_id(drone)]
    types = ["drone", *(a.type for a in ground), "dropped_sensor"]
    layers = ["air", *(["ground"] * len(ground)), "ground"]
    limits = np.array([drone.speed_mps, *(a.speed_mps for a in ground), 1.25])
    m = len(ids)
    pos = np.full((T, m, 2), np.nan)
    goals = np.full((T, m, 2), np.nan)
    speeds = np.full((T, m), np.nan)
    active = np.zeros((T, m), dtype=bool)
    after = np.arange(T) > k_drop  # rows after the pre-drop row at t_drop
    # Drone: straight line at full speed, inactive after the drop.
    heading = (drop_at - staging) / np.hypot(*(drop_at - staging))
    for k in range(T):
        if not after[k]:
            pos[k, 0] = staging + heading * drone.speed_mps * min(t[k], t_drop)
            goals[k, 0] = drop_at
            speeds[k, 0] = drone.speed_mps if t[k] < t_drop else 0.0
            active[k, 0] = True
    # Ground robots: walk toward spread goals at their limit, then hold.
    targets = [np.array([150.0, -100.0]), np.array([200.0, 150.0]), np.array([60.0, 20.0])]
    for j, a in enumerate(ground):
        goal = targets[j % len(targets)]
        span = goal - staging
        dist = float(np.hypot(*span))
        travelled = np.minimum(a.speed_mps * t, dist)
        pos[:, 1 + j] = staging + span / dist * travelled[:, None] + np.array([0.0, 3.0 * j])
        goals[:, 1 + j] = goal
        speeds[:, 1 + j] = np.where(travelled < dist, a.speed_mps, 0.0)
        active[:, 1 + j] = True
    # Sensor: appears at the drop point, drifts slowly toward the plume centre.
    sensor = m - 1
    centre = np.array(scenario.importance.spill, dtype=float) + np.array([0.0, 60.0])
    for k in np.flatnonzero(after):
        frac = min(1.0, (t[k] - t_drop) * 1.25 / max(1e-9, np.hypot(*(centre - drop_at))))
        pos[k, sensor] = drop_at + (centre - drop_at) * frac
        goals[k, sensor] = centre
        speeds[k, sensor] = 1.25 if frac < 1 else 0.0
        active[k, sensor] = True
    share = np.full((T, m), np.nan)
    share[active[:, 0], 0] = 1.0
    n_ground = active[:, 1:].sum(axis=1)
    weights = np.linspace(1.0, 2.0, m - 1)
    for k in range(T):
        w = np.where(active[k, 1:], weights, 0.0)
        share[k, 1:] = np.where(active[k, 1:], w / w.sum(), np.nan) if n_ground[k] else np.nan
    loss = np.where(after, 0.12 + 0.05 * np.exp(-(t - t_drop) / 60.0),
                    0.3 + 0.7 * np.exp(-t / 40.0))
    return RunRecord(
        strategy="two-layer",
        agent_ids=ids,
        agent_types=types,
        agent_layers=layers,
        speed_limits=limits,
        bounds=scenario.region.bounds,
        t=t,
        positions=pos,
        goals=goals,
        speeds=speeds,
        active=active,
        area_share=share,
        loss_raw=loss * 1000.0,
        loss=loss,
        drop_time_s=t_drop,
        drops=[DropEvent(t_drop, drone.id, ids[-1], (float(drop_at[0]), float(drop_at[1])))],
    )


# Helpers ---------------------------------------------------------------------------------


def assert_readable_png(path: Path, min_bytes: int = 20_000) -> np.ndarray:
    """The file exists, is a PNG of a real size, and is not a blank canvas."""
    assert path.exists(), path
    assert path.stat().st_size > min_bytes, (path, path.stat().st_size)
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.width >= 600 and im.height >= 400, im.size
        pixels = np.asarray(im.convert("L"), dtype=float)
    assert pixels.std() > 15.0, f"{path.name} looks blank (std {pixels.std():.1f})"
    # Many distinct grey levels: a heatmap / curves, not a few flat areas.
    assert len(np.unique(pixels)) > 60, path.name
    return pixels


@pytest.fixture(scope="module")
def sarasota() -> Scenario:
    return scenario.load(SARASOTA)


@pytest.fixture(scope="module")
def synthetic(sarasota: Scenario) -> RunRecord:
    return two_layer_record(sarasota)


@pytest.fixture(scope="module")
def short_runs(sarasota: Scenario) -> tuple[Scenario, list[RunRecord]]:
    """The three strategies on Sarasota cut to 80 s: past the drop (~26 s), still short."""
    from planner.strategies import simulate

    data = sarasota.model_dump(mode="json")
    data["control"]["t_final_s"] = 80.0
    short = scenario.from_dict(data)
    return short, [simulate(short, s) for s in ("ground-only", "standard", "two-layer")]


# Synthetic record ------------------------------------------------------------------------


@pytest.mark.extended
def test_run_figures_from_a_synthetic_record(tmp_path, sarasota, synthetic):
    written = figures.write_run_figures(synthetic, sarasota, tmp_path, animation=False)
    names = sorted(p.name for p in written)
    assert names == sorted(f"two-layer_{n}.png" for n in
                           ("importance", "three_panel", "trajectories", "voronoi", "3d"))
    for path in written:
        assert_readable_png(path)


def test_drop_rows_split_the_drop_instant(synthetic):
    before, after = plotting.drop_rows(synthetic)
    assert after == before + 1
    assert synthetic.t[before] == pytest.approx(synthetic.drop_time_s)
    assert synthetic.t[after] == pytest.approx(synthetic.drop_time_s)
    assert synthetic.active[before, 0] and not synthetic.active[before, -1]  # drone flying
    assert synthetic.active[after, -1] and not synthetic.active[after, 0]  # sensor landed
    labels = [label for label, _ in plotting.snapshot_times(synthetic)]
    assert [lab.split(" (")[0] for lab in labels] == ["start", "before drop", "after drop",
                                                      "end"]


def test_layers_follow_the_record(synthetic):
    before, after = plotting.drop_rows(synthetic)
    assert plotting.layers_at(synthetic, before) == {"air": [0], "ground": [1, 2, 3]}
    assert plotting.layers_at(synthetic, after) == {"ground": [1, 2, 3, 4]}


def test_three_panel_draws_the_recorded_curves(synthetic, sarasota):
    fig = figures.plot_three_panel(synthetic, sarasota)
    share, loss, speed = fig.axes
    # The loss panel holds the recorded curve itself, not a recomputation.
    curve = next(line for line in loss.get_lines() if line.get_label() == "H(t) / H(0)")
    np.testing.assert_array_equal(curve.get_ydata(), synthetic.loss)
    assert len(share.get_lines()) >= len(synthetic.agent_ids)
    assert speed.get_ylabel().endswith("(m/s)") and loss.get_xlabel() == ""
    assert speed.get_xlabel() == "time t (s)"
    drops = [ln for ln in loss.get_lines() if ln.get_label().startswith("drop")]
    assert drops and drops[0].get_xdata()[0] == pytest.approx(synthetic.drop_time_s)
    figures.plt.close(fig)


def test_animation_gif_frames_move(tmp_path, synthetic, sarasota):
    paths = animation.write_animation(synthetic, sarasota, tmp_path / "run", max_frames=8,
                                      progress=False)
    gif = tmp_path / "run.gif"
    assert gif in paths and gif.stat().st_size > 20_000
    samples = animation.frame_samples(synthetic, 8)
    with Image.open(gif) as im:
        assert im.n_frames == len(samples)
        im.seek(0)
        first = np.asarray(im.convert("L"), dtype=float)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("L"), dtype=float)
    assert first.std() > 15.0
    assert np.mean(np.abs(first - last)) > 1.0  # agents and cells moved between frames


def test_frame_samples_keep_the_drop_and_the_end(synthetic):
    samples = animation.frame_samples(synthetic, 10)
    before, after = plotting.drop_rows(synthetic)
    assert {before, after, len(synthetic.t) - 1} <= set(samples.tolist())
    assert len(samples) <= 13 and np.all(np.diff(samples) > 0)


# Real runs -------------------------------------------------------------------------------


# ~10 PNGs of real runs: about 5 s on an idle machine.
@pytest.mark.extended
@pytest.mark.timeout(120)
def test_comparison_and_run_figures_from_real_runs(tmp_path, short_runs):
    short, records = short_runs
    two_layer = records[2]
    assert two_layer.drop_time_s is not None  # the run reaches the drop within 80 s
    pair = [records[0], two_layer]
    written = figures.write_comparison_figures(pair, short, tmp_path, animation=False)
    assert written[0].name == "comparison.png"
    assert_readable_png(written[0])
    expected = {"comparison.png", "two-layer_3d.png"} | {
        f"{s}_{n}.png" for s in ("ground-only", "two-layer")
        for n in ("importance", "three_panel", "trajectories", "voronoi")}
    assert {p.name for p in written} == expected
    for path in written:
        assert_readable_png(path)


def test_comparison_marks_thresholds_and_each_strategy(short_runs):
    short, records = short_runs
    fig = figures.plot_comparison(records, short)
    ax = fig.axes[0]
    labels = [ln.get_label() for ln in ax.get_lines()]
    for s in ("ground-only", "standard", "two-layer"):
        assert any(lab.startswith(s) for lab in labels), labels
    levels = {round(float(ln.get_ydata()[0]), 3) for ln in ax.get_lines()
              if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]}
    assert {0.5, 0.185} <= levels
    figures.plt.close(fig)


def test_cells_are_the_planners_partition(short_runs):
    """The cells drawn for a sample are planner.integrals.partition of its positions."""
    from planner import importance
    from planner.integrals import partition

    short, records = short_runs
    rec = records[1]
    k = len(rec.t) // 2
    members, cells = plotting.CellCache(rec, short).cells(k, "ground")
    expected = partition(rec.positions[k, members], rec.bounds, importance.from_scenario(short))
    assert len(cells) == len(members) == len(rec.agent_ids)
    for got, want in zip(cells, expected.cells, strict=True):
        np.testing.assert_allclose(got, want)


def test_sweep_summary_figure(tmp_path):
    from planner.lab.sweep import parse_vary

    axis = parse_vary("drone.speed=2,5,10")
    rows = []
    for v, t in ((2, 62.0), (5, 30.0), (10, 20.0)):
        rows.append({"drone.speed": str(v), "strategy": "two-layer", "time_to_18_5_s": t,
                     "error": ""})
        rows.append({"drone.speed": str(v), "strategy": "ground-only", "time_to_18_5_s": 220.0,
                     "error": ""})
    [path] = figures.write_sweep_figures(rows, [axis], tmp_path)
    assert path.name == "sweep_drone_speed.png"
    assert_readable_png(path, min_bytes=15_000)
    [pdf] = figures.write_sweep_figures(rows, [axis], tmp_path, form=plotting.FigureFormat("pdf"))
    assert pdf.name == "sweep_drone_speed.pdf" and pdf.read_bytes().startswith(b"%PDF")
    fig = figures.plot_sweep_parameter(rows, "drone.speed", axis.labels())
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    np.testing.assert_array_equal(lines["two-layer"].get_ydata(), [62.0, 30.0, 20.0])
    np.testing.assert_array_equal(lines["two-layer"].get_xdata(), [2.0, 5.0, 10.0])
    figures.plt.close(fig)


def test_three_panel_shades_trapping(synthetic, sarasota):
    import dataclasses

    from planner.record import TrappingEvent

    trapped = dataclasses.replace(
        synthetic, trapping=[TrappingEvent("drone-1", 5.0, 20.0, 0.1, 300.0)])
    fig = figures.plot_three_panel(trapped, sarasota)
    speed = fig.axes[2]
    spans = [p for p in speed.patches if p.get_label() == "drone-1 trapped"]
    assert len(spans) == 1
    x0, width = spans[0].get_x(), spans[0].get_width()  # a Rectangle in data x
    assert (x0, x0 + width) == pytest.approx((5.0, 20.0))
    figures.plt.close(fig)


# Formats and the one face ------------------------------------------------------------------


def _pdf_fonts(path: Path) -> set[str]:
    """The base font names a PDF embeds, without their subset prefix (ABCDEF+)."""
    import re

    names = re.findall(rb"/BaseFont /([A-Za-z0-9+\-]+)", path.read_bytes())
    return {n.decode().split("+")[-1] for n in names}


def test_save_takes_a_str_or_a_path_and_the_format_asked_for(tmp_path):
    fig, ax = plotting.plt.subplots()
    ax.plot([0, 1], [1, 0])
    written = plotting.save(fig, str(tmp_path / "x" / "three.pdf"))  # a str: no AttributeError
    assert written == tmp_path / "x" / "three.pdf"
    assert written.read_bytes().startswith(b"%PDF")
    for kind, magic in (("svg", b"<?xml"), ("png", b"\x89PNG")):
        fig, ax = plotting.plt.subplots()
        ax.plot([0, 1], [1, 0])
        path = plotting.save(fig, tmp_path / "y.png", plotting.FigureFormat(kind, 50))
        assert path == tmp_path / f"y.{kind}" and path.read_bytes().startswith(magic)
    with Image.open(tmp_path / "y.png") as small:  # 6.4 x 4.8 in at 50 dpi, cropped tight
        assert small.width < 6.4 * 50 and small.height < 4.8 * 50
    with pytest.raises(ValueError, match="jpg"):
        plotting.FigureFormat("jpg")


FONT_SNIPPET = """
import sys
from pathlib import Path
from planner import scenario
from planner.lab import figures, plotting
from gcs.output.loss_plot import write_loss_plot
from tests.test_figures import two_layer_record
sc = scenario.load(sys.argv[1])
out = Path(sys.argv[2])
figures.write_run_figures(two_layer_record(sc, t_final=40.0), sc, out, animation=False,
                          form=plotting.FigureFormat("pdf"))
write_loss_plot(out / "loss.pdf", [0, 10, 20], [1.0, 0.5, 0.2], title="loss")
"""


def test_every_figure_has_one_face_whatever_matplotlibrc_says(tmp_path):
    import os
    import subprocess
    import sys

    rc = tmp_path / "rc"
    rc.mkdir()
    (rc / "matplotlibrc").write_text("font.family: serif\nmathtext.fontset: cm\n")
    env = dict(os.environ, MATPLOTLIBRC=str(rc), PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    out = tmp_path / "figs"
    proc = subprocess.run([sys.executable, "-c", FONT_SNIPPET, str(SARASOTA), str(out)],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    pdfs = sorted(out.glob("*.pdf"))
    assert {p.name for p in pdfs} >= {"two-layer_importance.pdf", "two-layer_3d.pdf",
                                      "two-layer_three_panel.pdf", "loss.pdf"}
    faces = {p.name: _pdf_fonts(p) for p in pdfs}
    assert all(f and f <= {"DejaVuSans", "DejaVuSans-Oblique"} for f in faces.values()), faces
