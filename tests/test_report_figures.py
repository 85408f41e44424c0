"""The report's figures from sweeps shaped as a user's own (one optimiser; one demo size; no switching run), checked
on the matplotlib figure objects as they are written: no text leaves the canvas, no legend covers an axes' data,
no empty figure or panel, labels name only what varies, a single size is one tick, intervals only where n > 1."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.text import Text
from matplotlib.transforms import Bbox
from mlflow.tracking import MlflowClient
from test_report import _log_trial

from geoadapt.report import NOMINAL, SweepRuns, TrialRun, condition_text, results_table, write_report
from geoadapt.report.draw import DODGE_SPAN
from geoadapt.report.write import FIGURES, FigureInputs, write_figures

FIG1, FIG3, FIG4, FIG5 = ("fig1_sample_efficiency.png", "fig3_switching_training.png", "fig4_switch_rate.png",
                          "fig5_generalisation.png")


def _trial(client, exp, parent, cls, opt, demos, seed, rate, switch=0.0, history=(), **extra):
    params = {"target_class": cls, "optimiser": opt, "demo_timesteps": str(demos), "seed": str(seed),
              **{k: str(v) for k, v in extra.items()}}
    name = f"{cls}-{opt}-{demos}-{'-'.join(f'{v}' for v in extra.values())}-{seed}"
    _log_trial(client, exp, parent, name, params, {"eval/success_rate": rate, "eval/switch_rate": switch,
                                                   "data/demo_timesteps": float(demos), "data/env_steps": 0.0},
               history=history)


def _one_optimiser(client, exp, parent):
    """Every method with CEM, two sizes, two seeds; hard switching at two epsilons evaluated during training."""
    for seed in (0, 1):
        for demos in (250, 1000):
            _trial(client, exp, parent, "obs_align", "cem", demos, seed, 0.5 + 0.4 * (demos > 250) + 0.05 * seed)
            _trial(client, exp, parent, "residual", "cem", demos, seed, 0.3 + 0.1 * seed)
            for eps in (0.1, 0.3):
                final = 0.8 - eps - (demos == 250) / 10
                _trial(client, exp, parent, "hard_switch", "cem", demos, seed, final, switch=0.2 - eps / 2,
                       history=[(0, 0.1), (1, final / 2 + seed / 10), (2, final)], epsilon=eps)


def _one_size(client, exp, parent):
    """One demo size (500), two optimisers; soft switching beside hard; one method with a single seed."""
    for seed in (0, 1):
        for opt in ("cem", "sgd"):
            _trial(client, exp, parent, "obs_align", opt, 500, seed, 1.0)  # equal lines: dodged, not hidden
            _trial(client, exp, parent, "scratch", opt, 500, seed, 0.4 + 0.2 * seed)
            _trial(client, exp, parent, "soft_switch", opt, 500, seed, 0.9, switch=0.12)
            _trial(client, exp, parent, "hard_switch", opt, 500, seed, 0.95, switch=0.05, epsilon=0.1)
    _trial(client, exp, parent, "residual", "sgd", 500, 0, 0.8)


def _no_switching(client, exp, parent):
    """No switching run, one seed, two goals by two frictions with one of the four conditions never run."""
    conditions = [("15.0,26.0", None), ("15.0,26.0", 0.4), ("14.0,-14.0", None)]
    for goal, friction in conditions:
        env = {"env.friction": friction} if friction is not None else {}
        for demos in (500, 2000):
            _trial(client, exp, parent, "obs_align", "cem", demos, 0, 0.9, goal=goal, **env)
            _trial(client, exp, parent, "scratch", "sgd", demos, 0, 0.3 + demos / 10000, goal=goal, **env)


SHAPES = {"one_optimiser": _one_optimiser, "one_size": _one_size, "no_switching": _no_switching}


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """The three sweeps in one sqlite store, and each report's written files and the figures as written."""
    tmp = tmp_path_factory.mktemp("report_figures")
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp / 'mlflow.db'}")
    out = {}
    for name, fill in SHAPES.items():
        exp = client.create_experiment(name, artifact_location=(tmp / f"art-{name}").as_uri())
        parent = client.create_run(exp, run_name=name, tags={"geoadapt.role": "sweep"}).info.run_id
        fill(client, exp, parent)
        seen: dict[str, dict] = {}
        write_report(client, name, tmp / name, log_to_parent=False,
                     on_figure=lambda file, fig, seen=seen: seen.setdefault(file, _inspect(fig)))
        out[name] = (tmp / name, seen)
    return out


def _data_bbox(ax, renderer) -> Bbox | None:
    """The display bbox of every data point drawn in ``ax`` (lines, bars, bands, images)."""
    xy = [line.get_transform().transform(np.asarray(line.get_xydata(), dtype=float)) for line in ax.lines]
    for c in ax.collections:
        xy += [c.get_transform().transform(p.vertices) for p in c.get_paths() if len(p.vertices)]
    xy = [p[np.isfinite(p).all(axis=1)] for p in xy]
    boxes = [Bbox.from_extents(*p.min(axis=0), *p.max(axis=0)) for p in xy if len(p)]
    boxes += [im.get_window_extent(renderer) for im in ax.images]
    return Bbox.union(boxes) if boxes else None


def _drawn_texts(fig) -> list[Text]:
    """The figure's non-empty visible texts that a draw renders: tick labels of ticks outside the view (which
    matplotlib keeps but does not draw) aside."""
    hidden = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            eps = 1e-9 * max(1.0, abs(hi - lo))
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not lo - eps <= tick.get_loc() <= hi + eps:
                    hidden |= {id(tick.label1), id(tick.label2)}
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip() and id(t) not in hidden]


def _inspect(fig) -> dict:
    """Check the figure as it is about to be written; return what the tests assert on afterwards."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    for text in _drawn_texts(fig):
        box = text.get_window_extent(renderer)
        assert (box.x0 >= canvas.x0 - 1 and box.y0 >= canvas.y0 - 1 and box.x1 <= canvas.x1 + 1
                and box.y1 <= canvas.y1 + 1), f"text {text.get_text()!r} leaves the canvas: {box} of {canvas}"
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    for ax in fig.axes:
        assert ax.lines or ax.collections or ax.images, "an empty panel is written"
        data = _data_bbox(ax, renderer)
        for legend in legends:
            assert data is None or not legend.get_window_extent(renderer).overlaps(data), "a legend covers data"
    return {"axes": len(fig.axes),
            "labels": [t.get_text() for legend in legends for t in legend.get_texts()],
            "title": fig.get_suptitle(),
            "xticks": [[t.get_text() for t in ax.get_xticklabels()] for ax in fig.axes],
            "x": [np.concatenate([np.asarray(line.get_xdata(), dtype=float) for line in ax.lines
                                  if line.get_gid() == "points"] or [np.empty(0)]) for ax in fig.axes],
            "panels": [ax.get_title() for ax in fig.axes],
            "bars": sum(isinstance(c, LineCollection) for ax in fig.axes for c in ax.collections)}


@pytest.mark.smoke
@pytest.mark.parametrize("shape", list(SHAPES))
def test_every_written_figure_keeps_text_on_the_canvas_and_legends_off_the_data(reports, shape):
    out, seen = reports[shape]
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(seen), "a figure was written without passing the checks"
    assert FIG1 in pngs and "fig2_cargoal.png" in pngs
    from PIL import Image

    for name in pngs:
        img = np.asarray(Image.open(out / name))
        assert img.shape[0] > 200 and img.std() > 10  # a drawing, not a blank canvas


@pytest.mark.smoke
def test_one_optimiser_labels_name_only_what_varies(reports):
    _, seen = reports["one_optimiser"]
    fig1 = seen[FIG1]
    assert fig1["axes"] == 1 and sorted(fig1["labels"]) == ["hard_switch (epsilon=0.1)", "hard_switch (epsilon=0.3)",
                                                             "obs_align", "residual"]
    assert "95% bootstrap CI" in fig1["title"] and fig1["bars"] > 0  # two seeds: intervals
    # the optimiser is fixed and not named; the sizes vary, and each epsilon at each is a line of its own
    assert sorted(seen[FIG3]["labels"]) == [f"ε={e}, demo size={d}" for e in (0.1, 0.3) for d in (1000, 250)]
    fig4 = seen[FIG4]["labels"]  # the two sizes are lines of their own, never pooled under one interval
    assert sorted(fig4) == ["hard switching, demo size=1000", "hard switching, demo size=250"]


@pytest.mark.smoke
def test_one_demo_size_is_one_tick_and_points_dodge_only_within_it(reports):
    _, seen = reports["one_size"]
    fig1 = seen[FIG1]
    assert fig1["xticks"] == [["500"], ["500"]]
    assert all(np.all(np.abs(x) <= DODGE_SPAN) and len(np.unique(x)) == len(x) for x in fig1["x"])
    assert sorted(fig1["labels"]) == ["hard_switch", "obs_align", "residual", "scratch", "soft_switch"]
    assert "where n > 1" in fig1["title"]  # residual has one seed: no bar for it, the title says so
    assert seen[FIG4]["xticks"] == [["0.1"]]
    assert "soft switching (argmax), optimiser=cem" in seen[FIG4]["labels"]
    assert FIG3 not in seen  # no run was evaluated during training: no Fig. 3


@pytest.mark.smoke
def test_no_switching_run_no_switching_figure_and_no_empty_panel(reports):
    out, seen = reports["no_switching"]
    assert not (out / FIG3).exists() and not (out / FIG4).exists()
    assert seen[FIG1]["bars"] == 0 and "no interval" in seen[FIG1]["title"]  # one seed
    assert seen[FIG5]["axes"] == 3  # two goals by two frictions, one never run: three panels, none empty
    assert sorted(seen[FIG5]["labels"]) == ["obs_align + cem", "scratch + sgd"]
    assert sorted(seen[FIG5]["panels"]) == ["friction=0.4", "nominal", "nominal"]  # rows: the goals
    table = (out / "results.md").read_text()
    assert "| goal (15, 26); friction=0.4 | obs_align + cem |" in table
    assert "## Geometry against learning from scratch" not in table  # one seed each: no pair to compare, no header


def _run(i, cls, opt, demos, rate, seed=0, **extra):
    params = {"target_class": cls, "optimiser": opt, "demo_timesteps": str(demos), "seed": str(seed),
              **{k: str(v) for k, v in extra.items()}}
    return TrialRun(f"r{i}", f"t{i}", "FINISHED", params, {"eval/success_rate": rate, "eval/switch_rate": 0.1,
                                                          "data/demo_timesteps": float(demos)})


@pytest.mark.exact
def test_sections_apply_only_to_the_runs_they_need():
    plain = [_run(0, "obs_align", "cem", 500, 0.9), _run(1, "scratch", "cem", 500, 0.5)]
    switching = plain + [_run(2, "hard_switch", "cem", 500, 0.8, epsilon=0.1)]
    trained = switching + [_run(3, "hard_switch", "cem", 500, 0.8, epsilon=0.2)]
    trained[-1].history["eval/success_rate"] = [(0, 0.1), (1, 0.5), (2, 0.8)]

    def applying(trials):
        inputs = FigureInputs(trials, "cargoal")
        return [s.file_name(inputs) for s in FIGURES if s.applies(inputs)]

    assert applying(plain) == [FIG1, "fig2_cargoal.png"]
    assert applying(switching) == [FIG1, "fig2_cargoal.png", FIG4]
    assert applying(trained) == [FIG1, "fig2_cargoal.png", FIG3, FIG4]
    # one condition: no geometry table; two conditions with no run from scratch: none either (no header alone)
    goals = [_run(i, "obs_align", "cem", 500, 0.9, seed=i % 2, goal=g) for i, g in enumerate(["1,2", "1,2", "3,4",
                                                                                           "3,4"])]
    table = results_table(SweepRuns("g", "1", [], goals))
    assert "## By task condition" in table and "Geometry against learning from scratch" not in table
    # the condition nothing is changed in has one name, in the table as in Fig. 5's panels
    shifted = [_run(i, "obs_align", "cem", 500, 0.9, seed=i % 2, **({"env.friction": 0.4} if i > 1 else {}))
               for i in range(4)]
    table = results_table(SweepRuns("e", "1", [], shifted))
    assert f"| {NOMINAL} | obs_align + cem |" in table and "| friction=0.4 | obs_align + cem |" in table
    assert condition_text(()) == NOMINAL == "nominal"


def _write(trials, tmp_path) -> dict[str, dict]:
    seen: dict[str, dict] = {}
    write_figures(FigureInputs(trials, "cargoal", None, (21.2, 21.2)), tmp_path,
                  lambda file, fig: seen.setdefault(file, _inspect(fig)))
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(seen)
    return seen


@pytest.mark.smoke
def test_the_quickstart_shape_pools_no_optimisers_or_sizes_in_fig4(tmp_path):
    """Every class with CEM and SGD at two sizes, one seed: Fig. 4 has a line per optimiser and size, and no bar."""
    trials, i = [], 0
    for cls in ("obs_align", "action_align", "action_realign", "soft_switch", "hard_switch", "residual", "scratch"):
        for opt in ("cem", "sgd"):
            for demos in (500, 2000):
                extra = {"epsilon": 0.1} if cls == "hard_switch" else {}
                trials.append(_run(i, cls, opt, demos, (i * 37 % 100) / 100, **extra))
                i += 1
    seen = _write(trials, tmp_path)
    assert FIG3 not in seen  # no evaluation during training
    fig4 = seen[FIG4]
    assert sorted(lbl for lbl in fig4["labels"] if lbl.startswith("hard")) == [
        f"hard switching, optimiser={o}, demo size={d}" for o in ("cem", "sgd") for d in (2000, 500)]
    assert fig4["bars"] == 0 and "no interval" in fig4["title"] and "95%" not in fig4["title"]
    assert sorted(seen[FIG1]["labels"]) == sorted({t.target_class for t in trials})  # ε=0.1 is fixed: not named


@pytest.mark.smoke
def test_long_labels_wrap_inside_the_canvas(tmp_path):
    """Lines told apart by many settings: their labels wrap, and the checks of every written figure still hold."""
    settings = [{"prior": p, "selection": s, "iterations": n, "population": m}
                for p in ("identity", "rigid_with_a_long_name") for s in ("train", "cross_val_with_a_long_name")
                for n, m in ((30, 64),)]
    trials = [_run(i, "obs_align_with_a_long_class_name", "cem", d, 0.5 + 0.1 * (i % 5), seed=seed, **extra)
              for i, (extra, d, seed) in enumerate((e, d, s) for e in settings for d in (100, 400) for s in (0, 1))]
    seen = _write(trials, tmp_path)
    assert len(seen[FIG1]["labels"]) == 4 and all("iterations" not in lbl for lbl in seen[FIG1]["labels"])


@pytest.mark.exact
def test_a_line_label_names_only_the_settings_that_vary_within_its_class_and_optimiser():
    from geoadapt.report.fig_efficiency import _line_label

    trials = [_run(0, "obs_align", "cem", 500, 0.9, **{"optim.population": 64}),
              _run(1, "obs_align", "sgd", 500, 0.9, **{"optim.lr": 0.01}),  # each optimiser's own, fixed: unnamed
              _run(2, "hard_switch", "sgd", 500, 0.9, epsilon=0.1, prior="identity"),
              _run(3, "hard_switch", "sgd", 500, 0.9, epsilon=0.3, prior="identity")]
    label = _line_label(trials)
    assert [label(t) for t in trials] == ["obs_align", "obs_align", "hard_switch (epsilon=0.1)",
                                          "hard_switch (epsilon=0.3)"]
