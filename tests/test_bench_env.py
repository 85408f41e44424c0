"""``geoadapt bench env`` and ``bench cem`` run and print one JSON object with every figure the issues name."""

import json
import subprocess
import sys


def test_bench_env_prints_json():
    proc = subprocess.run(
        [sys.executable, "-m", "geoadapt.cli", "bench", "env", "--json", "--steps", "300", "--vector-steps", "5",
         "--episodes", "8"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    for key in ("single_class", "single_make", "vector_16", "vector_64", "vector_256"):
        assert result[key]["physics_steps_per_s"] == result[key]["env_steps_per_s"] * result["frame_skip"]
        assert result[key]["env_steps_per_s"] > 0
    assert set(result["expert_success_rate"]) == {"30,0", "0,30", "-30,0", "21.2132,21.2132"}


def test_bench_cem_prints_the_speedup_and_its_ceiling():
    proc = subprocess.run(
        [sys.executable, "-m", "geoadapt.cli", "bench", "cem", "--json", "--population", "16", "--demo-timesteps",
         "200", "--minibatch", "32", "--repeats", "1"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["same_numbers"] is True and result["rows_per_member"] == 32
    for r in result["classes"].values():
        assert r["speedup"] == r["loop_s"] / r["batched_s"]
        assert r["speedup_ceiling_unshared"] == r["loop_s"] / r["one_pass_s"] and r["one_pass_s"] > 0
