"""The content-addressed cache: atomic publication, checksums, first writer wins."""

import os
import threading

import pytest

from pipeline.cache import Cache


def _writer(text):
    def build(tmp):
        (tmp / "a.txt").write_text(text)
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.bin").write_bytes(b"\x00\x01" * 100)
    return build


def test_put_get_roundtrip(tmp_path):
    cache = Cache(tmp_path)
    entry = cache.put("k1", _writer("hello"))
    assert cache.get("k1") == entry
    assert (entry / "a.txt").read_text() == "hello"
    assert cache.get("missing") is None


@pytest.mark.parametrize("damage", ["edit", "truncate", "delete", "add", "no_entry_json"])
def test_corrupt_entry_is_never_served(tmp_path, damage):
    cache = Cache(tmp_path)
    entry = cache.put("k1", _writer("hello"))
    if damage == "edit":
        (entry / "a.txt").write_text("hellO")
    elif damage == "truncate":
        (entry / "sub" / "b.bin").write_bytes(b"\x00")
    elif damage == "delete":
        (entry / "a.txt").unlink()
    elif damage == "add":
        (entry / "stray.txt").write_text("x")
    else:
        (entry / "ENTRY.json").unlink()
    assert cache.get("k1") is None
    assert not entry.exists(), "a corrupt entry must be removed so it is recomputed"


def test_failed_build_leaves_nothing(tmp_path):
    cache = Cache(tmp_path)

    def build(tmp):
        (tmp / "half.txt").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cache.put("k1", build)
    assert cache.get("k1") is None
    assert list(cache.tmp.iterdir()) == []


def test_concurrent_writers_first_wins(tmp_path):
    cache = Cache(tmp_path)
    barrier = threading.Barrier(4)
    results = []

    def build(tmp):
        (tmp / "a.txt").write_text("same")
        barrier.wait()

    threads = [threading.Thread(target=lambda: results.append(cache.put("k", build))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(results)) == 1
    assert cache.get("k") is not None
    assert [p.name for p in cache.tmp.iterdir()] == []
    assert os.listdir(cache.entries) == ["k"]


def test_input_memo_copied_over_another_is_ignored(tmp_path):
    cache = Cache(tmp_path)
    cache.remember_input_key("a" * 64, "key-of-a")
    cache.remember_input_key("b" * 64, "key-of-b")
    assert cache.input_key_memo("a" * 64) == "key-of-a"
    memos = tmp_path / "inputs"
    (memos / f"{'b' * 64}.json").write_bytes((memos / f"{'a' * 64}.json").read_bytes())
    assert cache.input_key_memo("b" * 64) is None          # names another file: not trusted
    text = (memos / f"{'a' * 64}.json").read_text().replace("key-of-a", "key-of-x")
    (memos / f"{'a' * 64}.json").write_text(text)
    assert cache.input_key_memo("a" * 64) is None          # edited: fails its checksum


def test_stale_temporary_folders_of_dead_processes_are_removed(tmp_path):
    import subprocess
    import sys

    cache = Cache(tmp_path)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    cache.tmp.mkdir(parents=True)
    (cache.tmp / f"abcd.{dead}.xyz").mkdir()
    (cache.tmp / f"abcd.{os.getpid()}.xyz").mkdir()       # a live writer's folder stays
    (cache.tmp / "oldstyle.xyz").mkdir()                   # no owner recorded: left by an older version
    assert cache.clean_stale() == 2
    assert [p.name for p in cache.tmp.iterdir()] == [f"abcd.{os.getpid()}.xyz"]
