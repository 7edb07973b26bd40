"""The on-disk tensor cache: built once, read back, rebuilt when corrupt, in memory where it cannot write."""

import os

import pytest
import torch

from torchcap import cache


def test_built_once_then_read(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHCAP_CACHE", str(tmp_path / "c"))
    calls = []

    def build():
        calls.append(1)
        return {"a": torch.arange(5)}

    first = cache.tensors("thing", "key-1", build)
    second = cache.tensors("thing", "key-1", build)
    assert calls == [1] and torch.equal(first["a"], second["a"])
    cache.tensors("thing", "key-2", build)  # another key is another entry
    assert len(calls) == 2 and len(list((tmp_path / "c").glob("thing-*.pt"))) == 2


def test_corrupt_entry_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHCAP_CACHE", str(tmp_path))
    cache.tensors("thing", "k", lambda: {"a": torch.ones(2)})
    (entry,) = tmp_path.glob("thing-*.pt")
    entry.write_bytes(b"cut short")
    assert torch.equal(cache.tensors("thing", "k", lambda: {"a": torch.zeros(2)})["a"], torch.zeros(2))


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_folder_warns_and_builds(tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    monkeypatch.setenv("TORCHCAP_CACHE", str(locked / "sub"))
    with pytest.warns(UserWarning, match="cannot write the cache"):
        assert cache.tensors("thing", "k", lambda: {"a": torch.ones(1)})["a"].item() == 1


def test_file_in_the_way_warns_and_builds(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TORCHCAP_CACHE", str(blocker / "sub"))
    with pytest.warns(UserWarning, match="cannot write the cache"):
        assert cache.tensors("thing", "k", lambda: {"a": torch.ones(1)})["a"].item() == 1
