"""``geoadapt export``: every target class, trained on a tiny budget, exported in every format and run by the docs'
own scripts (docs/bring_your_own.md) in a Python where ``import geoadapt`` fails (and, for ONNX, ``import torch``):
the actions equal ``load_adapter(...).act`` within 1e-5 on batches of 64 rows and of one, on observations that drive
actions onto the box's bounds and NaN ones; hard switching's member is carried as an explicit input and output,
through steps where the hysteresis keeps a base that is not the argmax and steps where it switches. A source that is
missing or corrupt, or a policy the trace cannot hold, is one line; nothing is written at ``--out`` then."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from adapt_fixtures import one_thread, random_base  # noqa: F401 (one_thread: autouse fixture)

import geoadapt
from geoadapt.adapters import ADAPTERS, SingleBaseAdapter, build_adapter
from geoadapt.export import FORMATS, ExportError, export_adapter, get_format
from geoadapt.kernels import torch_reference
from geoadapt.loading import LoadedAdapter
from geoadapt.tasks import get_task
from geoadapt.trial import run_trial

pytestmark = pytest.mark.smoke

DOC = Path(__file__).resolve().parent.parent / "docs" / "bring_your_own.md"
SECTION = "## The adapted policy out"
#: Blocks the modules named first on its command line, proves the block holds, then runs the script named second once
#: per job of the JSON list third (each job the script's own arguments): one interpreter for many files.
BLOCKED = """
import json, runpy, sys
blocked, script, jobs = sys.argv[1].split(","), sys.argv[2], json.loads(sys.argv[3])
for name in blocked:
    sys.modules[name] = None  # any import of it now raises ImportError
for name in blocked:
    try:
        __import__(name)
    except ImportError:
        pass
    else:
        raise SystemExit(f"{name} imported")
for job in jobs:
    sys.argv = [script, *job]
    runpy.run_path(script, run_name="__main__")
"""
STEPS, ROWS = 6, 64


def doc_scripts() -> dict[str, str]:
    """The section's Python blocks, by the runtime each imports: {"onnxruntime": ..., "torch": ...}."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index(SECTION):]
    section = section[:section.find("\n## ", 1)] if "\n## " in section[1:] else section
    blocks = re.findall(r"^```python\n(.*?)^```", section, re.S | re.M)
    return {("onnxruntime" if "import onnxruntime" in b else "torch"): b for b in blocks}


def _sharpen_switch(directory: Path) -> None:
    """The switching weights W scaled up, so that with epsilon the hysteresis both keeps and switches on the probe
    walk (a trained W of a tiny budget is near uniform)."""
    path = directory / "adapter.npz"
    with np.load(path, allow_pickle=False) as data:
        state = {k: data[k] for k in data.files}
    for key in [k for k in state if k.startswith("W.2.")]:
        state[key] = state[key] * 40.0
    np.savez(path, **state)


@pytest.fixture(scope="module")
def trials(tmp_path_factory, sweep_store) -> dict[str, Path]:
    """One tiny trained trial per registered target class, over the seeded random store: its artifacts directory."""
    root = tmp_path_factory.mktemp("export_trials")
    out = {}
    for name in ADAPTERS:
        config = {"target_class": name, "optimiser": "sgd", "demo_timesteps": 128, "iterations": 5,
                  "eval_episodes": 2, "env": {"max_episode_steps": 40}, "base_policies": str(sweep_store),
                  **({"epsilon": 0.3} if name == "hard_switch" else {})}
        run_trial(config, artifacts_dir=root / name)
        out[name] = root / name
    _sharpen_switch(out["hard_switch"])
    return out


def walk(rows: int, seed: int) -> np.ndarray:
    """Observations ``[STEPS, rows, 8]``: a random walk from starts at scales 1, 5 and 20 (far out, the actions lie
    beyond the box), a NaN and an infinite entry in the batch of 64."""
    rng = np.random.default_rng(seed)
    scale = np.asarray([1.0, 5.0, 20.0])[np.arange(rows) % 3][:, None]
    obs = [rng.normal(size=(rows, 8)) * scale]
    for _ in range(STEPS - 1):
        obs.append(obs[-1] + rng.normal(size=(rows, 8)) * scale * 0.3)
    obs = np.stack(obs).astype(np.float32)
    if rows > 2:
        obs[2, 0, 3], obs[3, 1, 0] = np.nan, np.inf
    return obs


def reference(directory: Path, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``load_adapter(...).act`` step by step from fresh episodes, and the member that acted (switching classes)."""
    loaded = geoadapt.load_adapter(directory)
    loaded.adapter.reset(np.ones(obs.shape[1], dtype=bool))
    actions, members = [], []
    for step in obs:
        actions.append(loaded.act(step))
        members.append(loaded.adapter.last_choice)
    return np.stack(actions), (np.stack(members) if members[0] is not None else None)


@pytest.fixture(scope="module")
def exported(trials, tmp_path_factory, cli_module) -> dict[tuple[str, str], dict]:
    """Every class in every format, through ``geoadapt export --json``: (class, format) -> what it printed."""
    root = tmp_path_factory.mktemp("exported")
    out = {}
    for name, directory in trials.items():
        for fmt in FORMATS.values():
            done = cli_module(["export", str(directory), "--format", fmt.name, "--out",
                                          str(root / f"{name}{fmt.suffix}"), "--json"])
            assert done.returncode == 0, done.stderr
            out[name, fmt.name] = json.loads(done.stdout)
    return out


def run_doc_script(runtime: str, jobs: list[tuple[str, np.ndarray]], tmp_path: Path, blocked: str) -> list[np.ndarray]:
    """The docs' script for ``runtime`` run on each (file, observations) of ``jobs``, in one ``python -I`` with the
    modules ``blocked``: the actions of each."""
    script = tmp_path / f"run_{runtime}.py"
    script.write_text(doc_scripts()[runtime])
    argv = []
    for i, (file, obs) in enumerate(jobs):
        np.save(tmp_path / f"obs{i}.npy", obs)
        argv.append([file, str(tmp_path / f"obs{i}.npy"), str(tmp_path / f"actions{i}.npy")])
    proc = subprocess.run([sys.executable, "-I", "-c", BLOCKED, blocked, str(script), json.dumps(argv)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [np.load(tmp_path / f"actions{i}.npy") for i in range(len(jobs))]


RUNTIMES = {"torchscript": ("torch", "geoadapt"), "onnx": ("onnxruntime", "geoadapt,torch")}


def test_the_docs_scripts_are_short_and_import_no_geoadapt():
    scripts = doc_scripts()
    assert set(scripts) == {"onnxruntime", "torch"}
    for text in scripts.values():
        code = [line for line in text.splitlines() if line.strip()]
        assert len(code) <= 13 and "geoadapt" not in text.replace('"geoadapt.json"', "")


@pytest.mark.parametrize("fmt", list(RUNTIMES))
def test_every_class_exported_acts_as_act_without_geoadapt(fmt, trials, exported, tmp_path):
    runtime, blocked = RUNTIMES[fmt]
    low, high = (np.asarray(b) for b in get_task("cargoal").action_bounds)
    cases = [(name, walk(rows, seed)) for name in trials for rows, seed in ((ROWS, 0), (1, 1))]  # a batch; one row
    for name, _ in cases:
        assert exported[name, fmt]["max_abs_error"] <= 1e-5 and Path(exported[name, fmt]["out"]).is_file()
    outputs = run_doc_script(runtime, [(exported[name, fmt]["out"], obs) for name, obs in cases], tmp_path, blocked)
    for (name, obs), got in zip(cases, outputs, strict=True):
        expected, _ = reference(trials[name], obs)
        assert got.shape == expected.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5, err_msg=f"{name} {fmt} rows={obs.shape[1]}")
        assert ((got >= low) & (got <= high)).all()
        if obs.shape[1] == ROWS:
            on_bounds = (expected == low) | (expected == high)
            assert on_bounds.mean() > 0.2, name  # the walk drives actions onto the box's bounds
            assert (expected[2, 0] == np.clip(0.0, low, high)).all()  # NaN in: NaN actions, executed as 0


def test_hard_switching_carries_its_member_through_the_file(trials, exported):
    """The file's member, fed back each step, is the member ``act`` kept: kept against the argmax (hysteresis) at some
    steps, switched at others."""
    directory = trials["hard_switch"]
    obs = walk(ROWS, 2)
    expected, members = reference(directory, obs)
    loaded = geoadapt.load_adapter(directory)
    with torch.no_grad():
        best = np.stack([loaded.adapter.log_weights(torch.as_tensor(o)).argmax(-1).numpy() for o in obs])
    kept = (members[1:] == members[:-1]) & (members[1:] != best[1:])
    switched = members[1:] != members[:-1]
    assert kept.sum() > 0 and switched.sum() > 0
    for fmt in FORMATS.values():
        signature = exported["hard_switch", fmt.name]["signature"]
        assert [i["name"] for i in signature["inputs"]] == ["obs", "member"]
        assert [o["name"] for o in signature["outputs"]] == ["action", "next_member"]
        assert signature["inputs"][1]["initial"] == -1 and signature["inputs"][1]["dtype"] == "int64"
        run = fmt.runner(Path(exported["hard_switch", fmt.name]["out"]))
        member = np.full(ROWS, -1, dtype=np.int64)
        for t, step in enumerate(obs):
            actions, member = run(step, member)
            np.testing.assert_array_equal(member, members[t])
            np.testing.assert_allclose(actions, expected[t], rtol=0, atol=1e-5)
        # the first five rows' episodes begin again: -1 there in the file, as act's reset of those rows
        loaded.adapter.reset(np.ones(ROWS, dtype=bool))
        for step in obs:
            loaded.act(step)
        fresh = np.arange(ROWS) < 5
        loaded.adapter.reset(fresh)
        actions, member = run(obs[0], np.where(fresh, -1, member))
        np.testing.assert_allclose(actions, loaded.act(obs[0]), rtol=0, atol=1e-5)
        np.testing.assert_array_equal(member, loaded.adapter.last_choice)


def test_stateless_classes_have_one_input_and_the_signature_is_in_the_file(exported):
    for (name, fmt), done in exported.items():
        embedded = FORMATS[fmt].read_signature(Path(done["out"]))
        assert embedded == done["signature"] and embedded["target_class"] == name
        assert embedded["outputs"][0]["low"] == [-1.0, 0.0, 0.0] and embedded["outputs"][0]["high"] == [1.0] * 3
        if name != "hard_switch":
            assert [i["name"] for i in embedded["inputs"]] == ["obs"]
            assert embedded["inputs"][0]["shape"] == ["batch", 8]


def test_a_bad_source_is_one_line_exit_2_and_writes_nothing(trials, tmp_path, cli_module, new_mlflow_store):
    broken = tmp_path / "broken"
    shutil.copytree(trials["obs_align"], broken)
    (broken / "adapter.npz").write_bytes(b"not an npz file")
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    out = tmp_path / "policy.onnx"
    for source, message in ((str(tmp_path / "nowhere"), "no such artifacts directory"),
                            (str(broken), "not a readable adapter file"),
                            ("models:/nobody@champion", "not readable from the model registry"),
                            ("models:/nobody", "not a registered model version")):
        done = cli_module(["export", source, "--format", "onnx", "--out", str(out), "--tracking-uri", uri])
        err = done.stderr.strip()
        assert done.returncode == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err
        assert done.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken", "mlflow.db"]  # no file, no temporary sibling


class RowByRow(SingleBaseAdapter):
    """A class written here, whose mean is computed one row at a time in Python: a trace bakes its example's rows."""

    name = "row_by_row"

    def mean_log_std(self, obs):
        return torch.stack([self.base(row[None])[0] for row in obs]), self.base.log_std


def test_a_policy_the_trace_cannot_hold_is_refused_and_the_old_file_kept(trials, tmp_path):
    task = get_task("cargoal")
    base = geoadapt.load_adapter(trials["obs_align"]).adapter.base
    adapter = RowByRow(base).set_action_box(*task.action_bounds).eval()
    loaded = LoadedAdapter(adapter, SimpleNamespace(task_spec=task, target_class="row_by_row", task="cargoal"), {}, {},
                           "a test's class")
    for fmt in FORMATS.values():
        out = tmp_path / f"policy{fmt.suffix}"
        out.write_bytes(b"the policy exported before")
        with pytest.raises(ExportError) as caught:
            export_adapter(loaded, fmt.name, out)
        message = str(caught.value)
        assert message.startswith(f"{out}: not written: ") and "\n" not in message and "the tracer warned" in message
        assert out.read_bytes() == b"the policy exported before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.onnx", "policy.pt"]


class TorchScriptBase(torch.nn.Module):
    """A base behind the base interface whose hidden layers are a TorchScript module (as an imported store's may be),
    built from a seeded random policy."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        policy = random_base(seed)
        self.config, self.obs_norm, self.mean_head, self.log_std = (policy.config, policy.obs_norm, policy.mean_head,
                                                                    policy.log_std)
        with torch_reference():
            self.body = torch.jit.trace(policy.body, torch.zeros(2, 8))

    def features(self, obs):
        return self.body(self.obs_norm(obs))

    def head(self, h):
        return self.mean_head(h)

    def forward(self, obs):
        return self.head(self.features(obs))

    def freeze(self):
        return self.eval().requires_grad_(False)


def test_a_class_and_bases_written_elsewhere_export(tmp_path):
    """The extension guide's own class (docs/examples/my_class.py) over a seeded base, and the hard switch over
    TorchScript bases: both formats act as ``act`` on batches of every size."""
    spec = importlib.util.spec_from_file_location("my_class", DOC.parent / "examples" / "my_class.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    task = get_task("cargoal")
    made = {"obs_shift": example.ObsShift(random_base(0)).set_action_box(*task.action_bounds),
            "hard_switch": build_adapter("hard_switch", [TorchScriptBase(i) for i in range(3)], epsilon=0.1,
                                         task=task)}
    gen = torch.Generator().manual_seed(0)
    for name, adapter in made.items():
        with torch.no_grad():
            for p in adapter.parameters():
                p.add_(torch.randn(p.shape, generator=gen) * 0.3)
        loaded = LoadedAdapter(adapter.eval(), SimpleNamespace(task_spec=task, target_class=name, task="cargoal"),
                               {}, {}, "a class of the docs")
        obs = walk(ROWS, 4)
        for fmt in FORMATS.values():
            done = export_adapter(loaded, fmt.name, tmp_path / f"{name}{fmt.suffix}")
            run = fmt.runner(Path(done["out"]))
            adapter.reset(np.ones(ROWS, dtype=bool))
            initial = adapter.initial_state(ROWS)
            state = None if initial is None else initial.numpy()
            for step in obs:
                actions, state = run(step, state)
                np.testing.assert_allclose(actions, loaded.act(step), rtol=0, atol=1e-5, err_msg=f"{name} {fmt.name}")


@pytest.mark.parametrize("name", list(FORMATS))
def test_a_format_whose_packages_are_missing_names_its_extra(name, monkeypatch):
    fmt = FORMATS[name]
    monkeypatch.setattr(type(fmt), "requires", ("geoadapt_no_such_module",))
    with pytest.raises(ExportError, match=f"--format {name}: needs geoadapt_no_such_module"):
        get_format(name)
    with pytest.raises(ExportError, match="unknown format"):
        get_format(name + "x")


def test_bench_export_times_a_source_in_every_format(trials, cli_module):
    """``geoadapt bench export --source``: one row per format and one for ``act``, each with its rate (no timing is
    asserted: the figures are for a person to read)."""
    done = cli_module(["bench", "export", "--source", str(trials["hard_switch"]), "--batch", "16",
                                  "--repeats", "1", "--json"])
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert [r["format"] for r in doc["rows"]] == [*FORMATS, "act (geoadapt, in process)"]
    files = [r for r in doc["rows"] if r["format"] in FORMATS]
    assert all(r["actions_per_s"] > 0 and r["batch1_calls_per_s"] > 0 and r["max_abs_error"] <= 1e-5 for r in files)
    assert doc["min_actions_per_s"] == min(r["actions_per_s"] for r in files) and doc["bar_actions_per_s"] == 10_000
