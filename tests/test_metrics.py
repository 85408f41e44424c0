"""The metrics sink: fan-out to writers, namespaced names, the console writer's rate and ETA, and
``geoadapt adapt --progress`` (progress on stderr, one JSON object on stdout)."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import pytest

from geoadapt.cli import main
from geoadapt.metrics import ConsoleWriter, MetricsSink, MetricsWriter, format_duration


class _Keep:
    def __init__(self, log: list, name: str) -> None:
        self.log, self.name = log, name

    def write(self, metrics, step) -> None:
        metrics["seen_by"] = self.name  # a writer may keep or change its copy
        self.log.append((self.name, step, metrics))

    def close(self) -> None:
        self.log.append((self.name, "closed"))


@pytest.mark.exact
def test_sink_fans_out_in_order_a_copy_each_and_closes_every_writer() -> None:
    log: list = []
    with MetricsSink([_Keep(log, "a")]).add(_Keep(log, "b")) as sink:
        sink({"train/loss": 1.5}, 3)
    assert log == [("a", 3, {"train/loss": 1.5, "seen_by": "a"}), ("b", 3, {"train/loss": 1.5, "seen_by": "b"}),
                   ("a", "closed"), ("b", "closed")]
    assert isinstance(sink, MetricsWriter) and isinstance(ConsoleWriter(), MetricsWriter)


@pytest.mark.exact
@pytest.mark.parametrize("key", ["loss", "/loss", "train/"])
def test_sink_refuses_a_metric_name_without_a_namespace(key: str) -> None:
    with pytest.raises(ValueError, match=f"metric '{key}' is not namespaced"):
        MetricsSink().write({"train/ok": 1.0, key: 2.0}, 1)


class _Clock:
    def __init__(self, *times: float) -> None:
        self.times = list(times)

    def __call__(self) -> float:
        return self.times.pop(0)


@pytest.mark.exact
def test_console_writer_rate_and_eta_from_the_first_write() -> None:
    out = io.StringIO()
    writer = ConsoleWriter(total=10, stream=out, clock=_Clock(100.0, 105.0, 107.0))
    writer.write({"train/iteration": 2.0, "train/loss": 0.123456, "eval/success_rate": 0.5}, 2)
    writer.write({"train/loss": 0.1}, 4)  # 2 steps in 2 s: 1 it/s, 6 to go
    first, second = out.getvalue().splitlines()
    assert first == "iteration 2/10 ( 20%) train/loss=0.1235 eval/success_rate=0.5 [- it/s, 0:00:05 elapsed]"
    assert second == "iteration 4/10 ( 40%) train/loss=0.1 [1 it/s, ETA 0:00:06, 0:00:07 elapsed]"


@pytest.mark.exact
def test_console_writer_without_a_total_shows_the_rate_only() -> None:
    writer = ConsoleWriter(clock=_Clock(0.0, 1.0, 3.0), keys=["train/loss"])
    writer.line({"train/loss": 2.0, "train/other": 1.0}, 1)
    assert writer.line({"train/loss": 1.0}, 5) == "iteration 5 train/loss=1 [2 it/s, 0:00:03 elapsed]"
    assert format_duration(3725.4) == "1:02:05"
    with pytest.raises(ValueError, match="total"):
        ConsoleWriter(total=0)


ADAPT = ["adapt", "--target-class", "soft_switch", "--optimiser", "awr", "--demo-timesteps", "100", "--env-steps",
         "0", "--iterations", "3", "--eval-episodes", "2", "--optim", "policy_steps=2", "--optim", "value_steps=2",
         "--json"]


def _progress_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("iteration ")]


@pytest.mark.smoke
def test_adapt_progress_goes_to_stderr_and_stdout_stays_one_json_object(capsys: pytest.CaptureFixture) -> None:
    assert main([*ADAPT, "--progress"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)  # exactly one JSON object, nothing else
    assert captured.out.count("\n") == 1 and doc["train/iterations"] == 3.0
    lines = _progress_lines(captured.err)
    assert [line.split()[1] for line in lines] == ["1/3", "2/3", "3/3"]  # one switching member: 3 x 1
    assert "train/loss=" in lines[0] and "ETA" in lines[-1]
    assert main(ADAPT) == 0
    assert not _progress_lines(capsys.readouterr().err)  # no --progress, no progress


@pytest.mark.smoke
def test_adapt_progress_in_a_subprocess() -> None:
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", *ADAPT, "--progress"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.splitlines()) == 1 and json.loads(proc.stdout)["config"]["iterations"] == 3
    assert len(_progress_lines(proc.stderr)) == 3
