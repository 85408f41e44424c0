"""A sweep's saved view of MLflow's runs table (geoadapt.mlflow.view), without a browser: the envelope against the
installed UI's own code, the version gate, the view's columns named by the function that names the runs' params,
and the tracker writing it once per sweep through its outbox (an outage, a resume, a second sweep, the UI's limit
of views, a version outside the gate). The browser that opens it: tests/test_ui.py."""

from __future__ import annotations

import base64
import json
import re
import urllib.parse
import zlib
from pathlib import Path
from types import SimpleNamespace

import mlflow
import pytest
from test_outbox import FakeMlflow

from geoadapt.commands import ui
from geoadapt.mlflow import view as mv
from geoadapt.mlflow.tags import SHARED_VIEW_PREFIX, VIEW_KEY, view_key, view_tag
from geoadapt.sweep.spec import load_spec, parse_spec
from geoadapt.sweep.tracking import params as tracking_params
from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

pytestmark = pytest.mark.exact

VIEW = mv.RunsView("Sweep qs", ("target_class", "optimiser"), ("eval/success_rate", "eval/switch_rate"),
                   "eval/success_rate", "max", 30)
PARENT = "0123456789abcdef0123456789abcdef"


def _bundle() -> str:
    js = Path(mlflow.__file__).parent / "server" / "js" / "build" / "static" / "js"
    return "\n".join(p.read_text(errors="replace") for p in sorted(js.glob("*.js")))


def _list(bundle: str, pattern: str) -> list[str]:
    return json.loads("[" + re.search(pattern, bundle).group(1) + "]")


def test_the_envelope_is_the_one_the_installed_ui_writes_and_reads():
    bundle = _bundle()
    # the tag and the URL parameter (67593: ex, o6), the envelope ("Save view": 53787.Ho), its compressed state
    # (the UI compresses: 89511.YP is true; 58180.z7 is "deflate;" + base64 of pako's zlib deflate)
    assert 'ee="viewStateShareKey",te="mlflow.sharedViewState."' in bundle and SHARED_VIEW_PREFIX == (
        "mlflow.sharedViewState.")
    assert "d=(e,t,i,a=i)=>JSON.stringify({name:e,createdAt:i,updatedAt:a,state:t})" in bundle
    assert "(0,A.YP)()?(0,ce.z7)(n):n" in bundle and 'f="deflate;"' in bundle
    assert "s.length>2e4" in bundle and mv.MAX_ENVELOPE == 20000  # the UI's limit on the tag value
    assert "M.length>=40" in bundle and mv.MAX_VIEWS == 40
    value = mv.envelope(VIEW, PARENT, 1700000000000)
    doc = json.loads(value)
    assert list(doc) == ["name", "createdAt", "updatedAt", "state"] and doc["name"] == "Sweep qs"
    assert doc["createdAt"] == doc["updatedAt"] == 1700000000000
    assert doc["state"].startswith("deflate;")
    state = json.loads(zlib.decompress(base64.b64decode(doc["state"][len("deflate;"):])))
    assert state == mv.view_state(VIEW, PARENT) and mv.read_envelope(value) == ("Sweep qs", state)
    # the reader (3878: Aa) keeps the search facets (57637.sO) and the UI state (1395.HC) less what a view never
    # holds (1395.hN); the state holds nothing else, and every facet and every saved UI key the UI defaults to
    facets = _list(bundle, r'const a=\[("searchFilter",[^\]]*)\],d="isPreview"')
    ui_keys = _list(bundle, r'1395\(e,t,n\)\{"use strict";n\.d\(t,\{HC:\(\)=>a,hN:\(\)=>s.*?const a=\[([^\]]*)\]')
    never = _list(bundle, r'1395\(e,t,n\)\{"use strict";n\.d\(t,\{HC:\(\)=>a,hN:\(\)=>s.*?,s=\[([^\]]*)\]')
    assert "{...(0,$e.G)(),...(0,B.pick)(e,We.sO)}" in bundle and "(0,B.omit)((0,B.pick)(e,Rn.HC),Rn.hN)" in bundle
    assert set(state) <= set(facets) | (set(ui_keys) - set(never))
    undefined_by_default = {"compareRunCharts", "compareRunSections", "chartsSearchFilter"}  # JSON leaves them out
    assert set(state) == set(facets) | (set(ui_keys) - set(never) - undefined_by_default)
    # their defaults, as the bundle states them (42057.G over 67593's constants, 1395.uY)
    assert ("const t=()=>({searchFilter:\"\",orderByKey:o.XM,orderByAsc:o.z$,startTime:o.xx,lifecycleFilter:o.ae,"
            "datasetsFilter:[],modelVersionFilter:o.eR})") in bundle
    assert 'const h=l.DATE,m=!1,g="ALL",v=(r.ATTRIBUTES,r.PARAMS,r.METRICS,r.TAGS,f.ACTIVE),y=p.ALL_RUNS' in bundle
    assert 'DATE:"attributes.start_time"' in bundle and 'ACTIVE="Active"' in bundle and 'ALL_RUNS="All Runs"' in bundle
    assert ("columnOrder:[],columnWidths:{},runsExpanded:{},runsPinned:[],runsHidden:[],runsVisibilityMap:{},"
            "runsHiddenMode:c.FIRST_10_RUNS,compareRunCharts:void 0,compareRunSections:void 0,viewMaximized:!1,"
            "runListHidden:!1,isAccordionReordered:!1,useGroupedValuesInCharts:!0,hideEmptyCharts:!0,groupBy:null,"
            'groupsExpanded:{},autoRefreshEnabled:!0,globalLineChartConfig:{xAxisKey:i.fj.STEP,lineSmoothness:0,'
            'selectedXAxisMetricKey:""}') in bundle
    assert mv._FACETS == {"searchFilter": "", "orderByKey": "attributes.start_time", "orderByAsc": False,
                          "startTime": "ALL", "lifecycleFilter": "Active", "datasetsFilter": [],
                          "modelVersionFilter": "All Runs"}
    assert 'e.SHOWALL="SHOW_ALL"' in bundle and 'STEP="step"' in bundle and 'e+".`"+t+"`"' in bundle


def test_the_state_is_the_sweeps_trials_sorted_with_the_views_columns():
    state = mv.view_state(VIEW, PARENT)
    assert state["searchFilter"] == f"tags.mlflow.parentRunId = '{PARENT}'"
    assert state["orderByKey"] == "metrics.`eval/success_rate`" and state["orderByAsc"] is False
    assert mv.view_state(mv.RunsView("v", (), ("train/loss",), "train/loss", "min"), PARENT)["orderByAsc"] is True
    assert state["selectedColumns"] == ["metrics.`eval/success_rate`", "metrics.`eval/switch_rate`",
                                        "params.`target_class`", "params.`optimiser`"]
    # widths apply only to columns the order lists: the table's leading ones first, then the chosen ones
    assert state["columnOrder"] == ["0", "attributes.`Run Name`", "runDateAndNestInfo", "duration",
                                    *state["selectedColumns"]]
    assert state["columnWidths"]["attributes.`Run Name`"] == 7 * 30 + 60
    assert mv.view_state(mv.RunsView("v", (), ("m",), "m", run_name_chars=200), PARENT)["columnWidths"][
        "attributes.`Run Name`"] == mv.MAX_RUN_NAME_WIDTH
    assert state["columnWidths"]["params.`optimiser`"] == 7 * len("optimiser") + 40
    assert state["runsHiddenMode"] == "SHOW_ALL"


def test_the_url_carries_the_key_and_no_search_facet():
    bundle = _bundle()
    # a search facet in the URL makes the UI skip the shared view (3878: We.sO.some(e=>a.has(e)))
    assert "if(We.sO.some(e=>a.has(e)))return void(R.current=null)" in bundle
    # the UI's own link: the runs tab, viewStateShareKey, compareRunsMode (3015: ue)
    assert "a.set(I.ex,i),n&&a.set(me.b,n)" in bundle and 'o="compareRunsMode"' in bundle
    url = mv.view_url("http://127.0.0.1:5000/", "7", "1700000000000abc12345")
    base, query = url.split("?", 1)
    assert base == "http://127.0.0.1:5000/#/experiments/7/runs"
    params = dict(urllib.parse.parse_qsl(query))
    assert params == {"viewStateShareKey": "1700000000000abc12345", "compareRunsMode": "TABLE",
                      "workflowType": "machine_learning"}
    facets = _list(bundle, r'const a=\[("searchFilter",[^\]]*)\],d="isPreview"')
    assert not set(params) & set(facets)


def test_the_share_key_has_the_uis_form_and_is_a_valid_tag():
    from mlflow.utils.validation import _validate_experiment_tag

    # the UI's keys (37889.yk): Date.now() then Math.random().toString(36).substring(2,10)
    assert "c=()=>{const e=Math.random().toString(36).substring(2,10);return(new Date).getTime()+e}" in _bundle()
    key = view_key(1700000000123, "9F3A0B1C2D3E4F5061728394A5B6C7D8")
    assert key == "17000000001239f3a0b1c" and re.fullmatch(r"\d{13}[0-9a-z]{8}", key)
    assert view_tag(key) == "mlflow.sharedViewState.17000000001239f3a0b1c"
    _validate_experiment_tag(view_tag(key), mv.envelope(VIEW, PARENT, 1700000000123))


def test_the_gate_is_the_versions_the_browser_test_covers():
    assert mv.UI_VERSIONS == ((3, 18), (3, 19))
    for version in ("3.18.0", "3.18.2", "3.18.3.dev0"):
        assert mv.ui_supported(version), version
    for version in ("3.17.2", "3.15.0", "3.19.0", "4.0.0", "", None, "not a version"):
        assert not mv.ui_supported(version), version
    assert mv.installed_ui_supported() == mv.ui_supported(mlflow.__version__)


def test_a_view_too_large_for_the_tag_does_not_fit():
    import random

    rng = random.Random(0)
    names = tuple("".join(rng.choice("abcdefghijklmnopqrstuvwxyz0123456789") for _ in range(40)) for _ in range(800))
    assert mv.fits(VIEW)
    assert not mv.fits(mv.RunsView("big", names, ("eval/success_rate",), "eval/success_rate"))


# -- the view's columns --------------------------------------------------------------------------------------------
def test_the_swept_params_are_the_space_named_as_the_runs_log_them():
    quickstart = load_spec("quickstart")
    view = tracking_params.sweep_view(quickstart.spec, quickstart.plan)
    # what the spec searched, in the order the runs log them; not what defaults fill in per class or optimiser
    # (alpha, prior, iterations, base_policies differ between the trials too)
    assert view.params == ("target_class", "optimiser", "demo_timesteps", "epsilon")
    assert view.metrics == ("eval/success_rate", "eval/switch_rate") and view.name == "Sweep quickstart"
    assert view.metric == "eval/success_rate" and view.mode == "max"
    assert view.run_name_chars == max(len(e.name) for e in quickstart.plan.trials)
    repeats = parse_spec("""\
name: r
fixed: {target_class: hard_switch, optimiser: sgd}
space:
  epsilon: {grid: [0.1, 0.3]}
repeats: 2
metric: train/loss
mode: min
trial_fn: noop
""")
    view = tracking_params.sweep_view(repeats.spec, repeats.plan)
    assert view.params == ("seed", "epsilon")  # repeats are seeds
    envs = parse_spec("name: envs\ntrial_fn: noop\nfixed: {target_class: obs_align, optimiser: cem}\nspace:\n"
                      "  env: {grid: [{}, {friction: 0.4}]}\n  eval_env: {grid: [{}, {start_radius: 15}]}\n")
    # the nominal trials take the task's default: still a swept param, its column showing both values
    assert tracking_params.sweep_view(envs.spec, envs.plan).params == ("env.friction", "eval_env.start_radius")
    assert view.metrics == ("train/loss", "eval/success_rate")  # a no-op trial reports no switch rate
    assert (view.metric, view.mode) == ("train/loss", "min")


def test_model_based_search_takes_its_columns_from_the_representative_configs():
    optuna = load_spec("seed_groups")
    assert optuna.plan.trials is None
    assert tracking_params.sweep_view(optuna.spec, optuna.plan).params == ("epsilon", "alpha")


def test_a_renamed_param_is_renamed_in_the_view(monkeypatch):
    """The columns come from the function that names the runs' params: a record logged in sections (as the trial
    record is about to be) gives the view the sections' names, with no second list to keep."""
    sections = {"target_class": "method", "optimiser": "method", "epsilon": "method", "demo_timesteps": "data"}
    logged = tracking_params.trial_params

    def in_sections(config):
        return {(f"{sections[k]}.{k}" if k in sections else k): v for k, v in logged(config).items()}

    monkeypatch.setattr(tracking_params, "trial_params", in_sections)
    quickstart = load_spec("quickstart")
    assert tracking_params.sweep_view(quickstart.spec, quickstart.plan).params == (
        "method.target_class", "method.optimiser", "data.demo_timesteps", "method.epsilon")


# -- the tracker writes it -----------------------------------------------------------------------------------------
class ViewMlflow(FakeMlflow):
    """The outbox tests' in-memory MLflow, with the experiment read back."""

    def __init__(self) -> None:
        super().__init__()
        self.tag_writes: list[str] = []

    def get_experiment(self, experiment_id):
        self._net("get_experiment")
        return SimpleNamespace(experiment_id=experiment_id, tags=dict(self.experiment_tags))

    def set_experiment_tag(self, experiment_id, key, value):
        super().set_experiment_tag(experiment_id, key, value)
        self.tag_writes.append(key)


def _tracker(sweep_dir: Path, fake: ViewMlflow) -> SweepTracker:
    tracker = SweepTracker(sweep_dir, "http://127.0.0.1:1", "exp", retry_max_s=0.1)
    tracker._client = fake
    return tracker


def _views(fake: ViewMlflow) -> dict[str, dict]:
    return {k[len(SHARED_VIEW_PREFIX):]: mv.read_envelope(v)[1] for k, v in fake.experiment_tags.items()
            if k.startswith(SHARED_VIEW_PREFIX)}


def test_the_view_is_written_once_per_sweep_through_the_outbox(tmp_path):
    fake = ViewMlflow()
    fake.down = True  # away from the first write: everything queues, on disk
    first = _tracker(tmp_path / "s1", fake)
    assert first.start_sweep("s", "name: s\n", "h", {}, view=VIEW) is None
    queued = [op["op"] for _, op in first.outbox.queue]
    assert queued[-2:] == ["bind_sweep", "save_view"]
    # the driver stops; the next one (a resume) sends the queue, and its own start writes no second view
    fake.down = False
    resumed = _tracker(tmp_path / "s1", fake)
    assert resumed.pump(budget_s=10, force=True)
    resumed.start_sweep("s", "name: s\n", "h", {}, view=VIEW)
    assert resumed.pump(force=True)
    parent = resumed.parent_run_id
    key = fake.runs[parent]["tags"][VIEW_KEY]
    views = _views(fake)
    assert list(views) == [key] and views[key]["searchFilter"] == f"tags.mlflow.parentRunId = '{parent}'"
    assert [k for k in fake.tag_writes if k.startswith(SHARED_VIEW_PREFIX)] == [view_tag(key)]
    # another sweep in the same experiment: a view of its own
    second = _tracker(tmp_path / "s2", fake)
    second.start_sweep("s", "name: s\n", "h", {}, view=VIEW)
    assert second.pump(force=True)
    other = fake.runs[second.parent_run_id]["tags"][VIEW_KEY]
    assert other != key and sorted(_views(fake)) == sorted([key, other])
    assert _views(fake)[other]["searchFilter"] == f"tags.mlflow.parentRunId = '{second.parent_run_id}'"


def test_no_view_outside_the_gate_or_past_the_uis_limit(tmp_path, monkeypatch, capsys):
    fake = ViewMlflow()
    monkeypatch.setattr(mlflow, "__version__", "3.19.0")
    tracker = _tracker(tmp_path / "new", fake)
    tracker.start_sweep("s", "name: s\n", "h", {}, view=VIEW)
    assert tracker.pump(force=True)
    assert VIEW_KEY not in fake.runs[tracker.parent_run_id]["tags"] and not _views(fake)
    monkeypatch.setattr(mlflow, "__version__", "3.18.2")
    big = mv.RunsView("big", tuple(f"{i:040d}{i * 7919 % 10007:05d}" for i in range(3000)), ("m",), "m")
    assert not mv.fits(big)
    too_big = _tracker(tmp_path / "big", fake)
    too_big.start_sweep("s", "name: s\n", "h", {}, view=big)
    assert too_big.pump(force=True)
    assert VIEW_KEY not in fake.runs[too_big.parent_run_id]["tags"] and not _views(fake)
    fake.experiment_tags.update({view_tag(f"{i:021d}"): "{}" for i in range(mv.MAX_VIEWS)})
    full = _tracker(tmp_path / "full", fake)
    full.start_sweep("s", "name: s\n", "h", {}, view=VIEW)
    assert full.pump(force=True)
    key = fake.runs[full.parent_run_id]["tags"][VIEW_KEY]
    assert view_tag(key) not in fake.experiment_tags and "holds 40 saved views" in capsys.readouterr().err


def test_geoadapt_ui_opens_the_view_when_the_store_and_the_ui_have_it(tmp_path, new_mlflow_store, monkeypatch):
    from mlflow.tracking import MlflowClient

    uri = new_mlflow_store(tmp_path / "mlflow.db")
    tracker = SweepTracker(tmp_path / "sweep", uri, "qs")
    tracker.start_sweep("qs", "name: qs\n", "h", {"metric": "eval/success_rate", "mode": "max"}, view=VIEW)
    assert tracker.pump(force=True)
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("qs")
    key = client.get_run(tracker.parent_run_id).data.tags[VIEW_KEY]
    base = "http://127.0.0.1:5000"
    assert ui.experiment_url(client, base, exp, "3.18.2") == mv.view_url(base, exp.experiment_id, key)
    fallback = ui.runs_url(base, exp.experiment_id, tracker.parent_run_id, "eval/success_rate", "max")
    assert ui.experiment_url(client, base, exp, "3.17.2") == fallback  # a UI the view is not known to open in
    assert ui.experiment_url(client, base, exp, None) == fallback
    client.delete_experiment_tag(exp.experiment_id, view_tag(key))  # a view the experiment no longer holds
    assert ui.experiment_url(client, base, client.get_experiment(exp.experiment_id), "3.18.2") == fallback
