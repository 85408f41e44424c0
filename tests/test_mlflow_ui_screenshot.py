"""``scripts/mlflow_ui_screenshot.py``: argument errors, the UI internals it relies on, and a real screenshot of a
store without a saved view (the runs page's state in local storage; the saved view's: tests/test_ui.py)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "mlflow_ui_screenshot.py"
CHROMIUM = Path("/usr/bin/chromium")
PARAMS = ["target_class", "optimiser", "demo_timesteps", "epsilon", "seed"]


def _load_script():
    spec = importlib.util.spec_from_file_location("mlflow_ui_screenshot", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _run(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def _one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.mark.smoke
def test_missing_db_and_bad_arguments_exit_2(tmp_path):
    out = str(tmp_path / "ui.png")
    _one_line_error(_run("--backend-store-uri", f"sqlite:///{tmp_path / 'none.db'}", "--experiment", "x",
                         "--out", out), "--backend-store-uri", "none.db")
    _one_line_error(_run("--backend-store-uri", "sqlite:///x.db", "--experiment", "x", "--out",
                         str(tmp_path / "ui.jpg")), "--out", ".png")
    _one_line_error(_run("--backend-store-uri", "sqlite:///x.db", "--experiment", "x", "--out",
                         str(tmp_path / "no" / "ui.png")), "--out", "does not exist")
    _one_line_error(_run("--backend-store-uri", "sqlite:///x.db", "--experiment", "x", "--out", out,
                         "--port", "80"), "--port")
    _one_line_error(_run("--experiment", "x", "--out", out), "--backend-store-uri", "--server")
    _one_line_error(_run("--server", "http://10.0.0.5:5000", "--experiment", "x", "--out", out), "--server",
                    "loopback")
    _one_line_error(_run("--server", "http://127.0.0.1:5000", "--backend-store-uri", "sqlite:///x.db",
                         "--experiment", "x", "--out", out), "--server")
    _one_line_error(_run("--server", "http://127.0.0.1:5000", "--port", "5001", "--experiment", "x", "--out", out),
                    "--port")
    assert not list(tmp_path.iterdir())


@pytest.mark.exact
def test_local_storage_keys_are_those_of_the_installed_ui():
    """The keys and values the script writes are internals of the UI: each must appear in the installed bundle."""
    import mlflow

    js = Path(mlflow.__file__).parent / "server" / "js" / "build" / "static" / "js"
    bundle = "\n".join(p.read_text(errors="replace") for p in js.glob("*.js"))
    m = _load_script()
    # LocalStorageUtils: [MLflowLocalStorage, version, scope, key].join("-"), scope = [component, id].join("-")
    assert '["MLflowLocalStorage",r.version,this.scope,e].join("-")' in bundle
    assert f'r.version="{m.LOCAL_STORAGE_VERSION}"' in bundle
    assert 'getStoreForComponent("ExperimentPage",' in bundle
    assert 'reactComponentStateKey="ReactComponentState"' in bundle
    # the persist key of the runs page is JSON.stringify(experimentIds.sort())
    assert "JSON.stringify(e.sort())" in bundle
    # useLocalStorage: `${key}_v${version}`
    assert "const o=(e,t)=>`${e}_v${t}`" in bundle
    storage = m.local_storage("7", m.runs_page_state(PARAMS, ["eval/success_rate"], ["abc"]))
    declared = {  # how the bundle declares each useLocalStorage key and its version
        "mlflow.assistant.panelOpen_v1": 'key:"mlflow.assistant.panelOpen",version:1',
        "mlflow.assistant.fab.autoOpenedOnFirstLoad_v1": 'key:"mlflow.assistant.fab.autoOpenedOnFirstLoad",version:1',
        "mlflow.workflowType_v1": 'key:"mlflow.workflowType",version:1',
        "mlflow.settings.telemetry.enabled_v1": 'const o=1,i="mlflow.settings.telemetry.enabled"',
        "mlflow.telemetry.info.alert.dismissed_v1": 'a="mlflow.telemetry.info.alert.dismissed",s=1',
    }
    page_key = 'MLflowLocalStorage-1.1-ExperimentPage-["7"]-ReactComponentState'
    assert sorted(storage) == sorted([page_key, *declared])
    for key, declaration in declared.items():
        assert declaration in bundle, key
        json.loads(storage[key])
    state = json.loads(storage[page_key])
    persisted = re.search(r'const a=\["selectedColumns",(.*?)\]', bundle).group(1)
    for field in ("columnOrder", "columnWidths", "runsExpanded", "runsHiddenMode"):
        assert f'"{field}"' in persisted and field in state
    assert state["runsExpanded"] == {"abc": True}
    assert state["selectedColumns"] == [f"params.`{p}`" for p in PARAMS] + ["metrics.`eval/success_rate`"]
    assert 'e+".`"+t+"`"' in bundle  # makeCanonicalSortKey


def _make_store(path: Path, trials: int = 8) -> tuple[str, str]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{path}")
    exp = client.create_experiment("ui-shot", artifact_location=(path.parent / "artifacts").as_uri())
    parent = client.create_run(exp, run_name="demo-sweep", tags={"geoadapt.role": "sweep"}).info.run_id
    for i in range(trials):
        tags = {"mlflow.parentRunId": parent, "geoadapt.role": "trial"}
        run = client.create_run(exp, run_name=f"trial-{i:02d}", tags=tags).info.run_id
        demos = [250, 500, 1000, 2000][i % 4]
        params = {"target_class": "soft_switch", "optimiser": ["adam", "cem"][i % 2], "demo_timesteps": demos,
                  "epsilon": 0.1, "seed": i // 4}
        for k, v in params.items():
            client.log_param(run, k, str(v))
        metrics = {"eval/success_rate": round(0.5 + 0.05 * i, 2), "eval/switch_rate": round(0.02 * i, 2),
                   "data/demo_timesteps": demos, "time/wall_s": round(30 + 3.7 * i, 1)}
        for k, v in metrics.items():
            client.log_metric(run, k, v)
        client.set_terminated(run)
    client.set_terminated(parent)
    return exp, parent


def _png_stats(path: Path) -> tuple[int, int, int, float]:
    """Width, height, number of distinct grey levels and the fraction of non-background pixels of a PNG."""
    import numpy as np
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        grey = np.asarray(im.convert("L"))
    background = np.bincount(grey.ravel()).argmax()
    return grey.shape[1], grey.shape[0], len(np.unique(grey)), float(np.mean(grey != background))


@pytest.mark.integration
def test_screenshot_end_to_end(tmp_path):
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: CI must install Debian's chromium (apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} is missing (Debian's chromium package): no browser to take the screenshot")
    pytest.importorskip("playwright.sync_api", reason="playwright (pip package) is not installed")
    db = tmp_path / "store" / "mlflow.db"
    db.parent.mkdir()
    _make_store(db)
    uri = f"sqlite:///{db}"
    out, compare = tmp_path / "ui.png", tmp_path / "compare.png"

    proc = _run("--backend-store-uri", uri, "--experiment", "ui-shot", "--out", str(out), "--compare-out",
                str(compare))
    assert proc.returncode == 0, proc.stderr[-2000:]
    for path, min_height in ((out, 400), (compare, 800)):
        width, height, levels, ink = _png_stats(path)
        assert width >= 1800 and height >= min_height, (path, width, height)
        assert levels > 20 and 0.02 < ink < 0.6, (path, levels, ink)  # text and icons, not a blank page
        assert path.stat().st_size > 30_000, path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.png", "store", "ui.json", "ui.png"]
    shown = json.loads((tmp_path / "ui.json").read_text())
    assert shown["experiment"] == "ui-shot" and [r["run_name"] for r in shown["runs"]] == [
        f"trial-{i:02d}" for i in range(8)]
    assert shown["runs"][3]["params"]["demo_timesteps"] == "2000"
    assert shown["runs"][3]["metrics"]["eval/success_rate"] == 0.65

    proc = _run("--backend-store-uri", uri, "--experiment", "no-such-experiment", "--out", str(tmp_path / "x.png"))
    _one_line_error(proc, "--experiment", "no-such-experiment")
    assert not (tmp_path / "x.png").exists()


def _needed_table(text: str) -> dict[tuple[str, int], float]:
    """(class + optimiser, demo timesteps) -> success, from a results page's "Demo timesteps needed" table."""
    section = text.split("## Demo timesteps needed", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[1][:1].isdigit():
            continue
        pair = re.sub(r" \(.*\)$", "", cells[0])
        for size, value in zip(cells[1].split(", "), cells[2].split(", "), strict=True):
            out[(pair, int(size))] = float(value)
    return out


@pytest.mark.exact
def test_the_docs_screenshot_shows_the_runs_of_the_committed_results():
    """docs/mlflow_ui.png is the saved view of the quickstart as published before the states prior, its runs as its
    sweep's tracker writes them with the metrics of the sweep docs/results/quickstart_rigid.md was made from
    (tests/quickstart_runs.py): the runs it shows (its manifest, docs/mlflow_ui.json) are the table's runs, with the
    table's success rates, and its columns are the view's."""
    shown = json.loads((ROOT / "docs" / "mlflow_ui.json").read_text())
    text = (ROOT / "docs" / "results" / "quickstart_rigid.md").read_text()
    assert shown["experiment"] == "quickstart_rigid" and shown["view"] == "Sweep quickstart_rigid"
    for run in shown["runs"]:
        assert list(run["params"]) == ["target_class", "optimiser", "demo_timesteps", "epsilon", "prior"]
        assert list(run["metrics"]) == ["eval/success_rate", "eval/switch_rate"]
    total = int(re.search(r"(\d+) trial runs", text).group(1))
    assert len(shown["runs"]) == total
    table = _needed_table(text)
    seen = {}
    for run in shown["runs"]:
        p, m = run["params"], run["metrics"]
        seen[(f"{p['target_class']} + {p['optimiser']}", int(p["demo_timesteps"]))] = float(
            f"{m['eval/success_rate']:.2f}")
    assert seen == table
