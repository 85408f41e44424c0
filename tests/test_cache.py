"""The content-addressed artifact cache: built once, shared, verified on read, corrupt entries rebuilt."""

from __future__ import annotations

import os
import stat
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from geoadapt.cache import ArtifactCache, cached_demos, demo_recipe, recipe_key
from geoadapt.demos import generate_demos, save_demos


@contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def mode(path: Path) -> str:
    return oct(stat.S_IMODE(path.stat().st_mode))


@pytest.mark.exact
def test_recipe_key_is_canonical():
    assert recipe_key({"a": 1, "b": [1, 2]}) == recipe_key({"b": [1, 2], "a": 1})
    assert recipe_key({"a": 1}) != recipe_key({"a": 2})
    assert demo_recipe((1, 2), 10, 0) != demo_recipe((1, 2), 10, 1)


@pytest.mark.smoke
def test_demos_built_once_then_shared(tmp_path):
    first = ArtifactCache(tmp_path)
    a = cached_demos((30.0, 0.0), 120, seed=2, cache=first)
    second = ArtifactCache(tmp_path)  # another trial, another sweep: a fresh cache object on the same store
    b = cached_demos((30.0, 0.0), 120, seed=2, cache=second)
    assert (first.stats.builds, first.stats.hits) == (1, 0)
    assert (second.stats.builds, second.stats.hits) == (0, 1)
    np.testing.assert_array_equal(a.obs, b.obs)
    cached_demos((30.0, 0.0), 120, seed=3, cache=second)
    assert second.stats.builds == 1  # a different recipe is a different entry


@pytest.mark.smoke
def test_corrupt_entry_is_detected_and_rebuilt(tmp_path):
    cache = ArtifactCache(tmp_path)
    good = cached_demos((0.0, 30.0), 100, seed=0, cache=cache)
    path = cache.path_for(demo_recipe((0.0, 30.0), 100, 0), ".npz")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    path.write_bytes(bytes(data))
    again = ArtifactCache(tmp_path)
    back = cached_demos((0.0, 30.0), 100, seed=0, cache=again)
    assert again.stats.rebuilt_corrupt == 1 and again.stats.builds == 1 and again.stats.hits == 0
    np.testing.assert_array_equal(back.obs, good.obs)
    # A missing sidecar is not trusted either.
    path.with_name(path.name + ".json").unlink()
    third = ArtifactCache(tmp_path)
    cached_demos((0.0, 30.0), 100, seed=0, cache=third)
    assert third.stats.rebuilt_corrupt == 1 and third.stats.builds == 1


@pytest.mark.smoke
def test_concurrent_requests_build_once(tmp_path):
    calls = []

    def build(tmp):
        calls.append(1)
        tmp.write_bytes(b"x" * 1000)

    caches = [ArtifactCache(tmp_path) for _ in range(4)]
    threads = [threading.Thread(target=c.get_or_build, args=({"kind": "t", "v": 1}, build)) for c in caches]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    assert sum(c.stats.hits for c in caches) == 3
    assert not [p for p in (tmp_path / "t").iterdir() if p.name.startswith(".")]  # no temporary file left


@pytest.mark.exact
def test_entries_and_sidecars_get_the_umask_mode(tmp_path):
    """A cache shared between users: entries come out as ``open`` would create them (0644 under umask 022), not
    at a temporary file's 0600; under umask 077 they stay private."""
    for mask, want in ((0o022, "0o644"), (0o077, "0o600")):
        with umask(mask):
            path = ArtifactCache(tmp_path / oct(mask)).get_or_build({"kind": "t", "v": 1},
                                                                    lambda tmp: tmp.write_bytes(b"x"), suffix=".bin")
        assert (mode(path), mode(path.with_name(path.name + ".json"))) == (want, want)


@pytest.mark.exact
def test_demo_files_get_the_umask_mode(tmp_path):
    """A demo file written by ``save_demos`` and a cached demo set (built through it) are 0644 under umask 022."""
    with umask(0o022):
        written = save_demos(generate_demos((30.0, 0.0), 20, seed=0), tmp_path / "d.npz")
        cache = ArtifactCache(tmp_path / "cache")
        cached_demos((30.0, 0.0), 20, seed=0, cache=cache)
    entry = cache.path_for(demo_recipe((30.0, 0.0), 20, 0), ".npz")
    assert {p.name: mode(p) for p in (written, entry, entry.with_name(entry.name + ".json"))} == {
        "d.npz": "0o644", entry.name: "0o644", entry.name + ".json": "0o644"}
