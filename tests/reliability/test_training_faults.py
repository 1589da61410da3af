"""Training faults: SIGKILL + --resume, a bundle write crashed at every step or failing midway,
and a full disk (a real 1 MiB tmpfs when this runs as root, an injected ENOSPC otherwise)."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

import seerl.bundle_write
from seerl.bundle import BundleError, load_bundle, verify_bundle
from seerl.cli import main
from tests.factories import make_bundle
from tests.reliability.training_faults import (
    bundle_shape,
    check_run,
    crash_every_write_step,
    kill_and_resume,
    train_args,
)

TIMESTEPS, CYCLES = 3200, 4


@pytest.mark.slow
def test_sigkilled_run_resumes_to_the_same_bundle_format(tmp_path):
    result = kill_and_resume(
        tmp_path / "run",
        timesteps=TIMESTEPS,
        cycles=CYCLES,
        kills=2,
        seed=0,
    )
    print(result["kills"])
    assert result["final_exit"] == 0, result["log"]
    # At least one kill landed mid-training (fewer than M snapshots on disk).
    assert any(k["killed"] and k["snapshots_at_kill"] < CYCLES for k in result["kills"]), result

    assert check_run(tmp_path / "run", CYCLES) == []
    assert main(train_args(tmp_path / "reference", TIMESTEPS, CYCLES)) == 0  # uninterrupted
    assert check_run(tmp_path / "reference", CYCLES) == []
    assert bundle_shape(tmp_path / "run" / "bundle") == bundle_shape(
        tmp_path / "reference" / "bundle"
    )


def test_bundle_write_crashed_at_every_step_leaves_a_whole_bundle(tmp_path):
    result = crash_every_write_step(tmp_path)
    print(result)
    assert result["problems"] == []
    assert result["crashes"] >= 10 and result["old_after_crash"] and result["new_after_crash"]


def test_bundle_write_failing_midway_keeps_the_previous_one(tmp_path, monkeypatch):
    target = make_bundle(tmp_path / "bundle", "gaussian", m_total=3, selected=(1, 2))
    before = verify_bundle(target)["bundle_id"]
    real, calls = seerl.bundle_write._fsync_write, []

    def failing(path, data):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(path))
        real(path, data)

    monkeypatch.setattr(seerl.bundle_write, "_fsync_write", failing)
    with pytest.raises(BundleError, match=r"cannot write the bundle .*Input/output error"):
        make_bundle(target, "gaussian", m_total=3, selected=(1, 2), seed=5)
    assert verify_bundle(target)["bundle_id"] == before and load_bundle(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]  # no temporary left


@contextlib.contextmanager
def small_disk(path: Path, size: str) -> Iterator[bool]:
    """A tmpfs of ``size`` at ``path`` (True), or a plain directory where mounting is not allowed
    (False: the caller injects ENOSPC instead)."""
    path.mkdir()
    mounted = (
        os.geteuid() == 0
        and shutil.which("mount") is not None
        and subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
            capture_output=True,
        ).returncode
        == 0
    )
    try:
        yield mounted
    finally:
        if mounted:
            subprocess.run(["umount", str(path)], check=True)


def _fill(disk: Path) -> None:
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        with contextlib.suppress(OSError):  # ENOSPC: full
            while True:
                os.write(fd, b"\0" * 4096)
    finally:
        os.close(fd)


def _enospc(monkeypatch, module, name: str) -> None:
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(args[0]) if args else None)

    monkeypatch.setattr(module, name, full)


def test_full_disk_bundle_write_is_a_clear_error(tmp_path, monkeypatch):
    with small_disk(tmp_path / "disk", "1m") as mounted:
        target = make_bundle(tmp_path / "disk" / "bundle", "gaussian", m_total=3, selected=(1, 2))
        before = verify_bundle(target)["bundle_id"]
        if mounted:
            _fill(tmp_path / "disk")
        else:
            _enospc(monkeypatch, seerl.bundle_write, "_fsync_write")
        with pytest.raises(BundleError, match=r"cannot write the bundle .*No space left on device"):
            make_bundle(target, "cnn_categorical", m_total=3, selected=(0, 1, 2))
        assert verify_bundle(target)["bundle_id"] == before
        left = sorted(p.name for p in (tmp_path / "disk").iterdir())
        assert left == (["bundle", "filler"] if mounted else ["bundle"])


def test_full_disk_during_training_is_a_clear_error(tmp_path, monkeypatch, capsys):
    with small_disk(tmp_path / "disk", "48k") as mounted:
        if not mounted:
            import trainer.snapshots.store

            _enospc(monkeypatch, trainer.snapshots.store, "save_replay_buffer")
            monkeypatch.setattr(
                trainer.snapshots.store.Reservoir,
                "save",
                lambda self, path: (_ for _ in ()).throw(
                    OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
                ),
            )
        run_dir = tmp_path / "disk" / "run"
        code = main(train_args(run_dir, TIMESTEPS, CYCLES))
        err = capsys.readouterr().err
        print(err)
        assert code == 2, err
        assert "no space left on device" in err and "--resume" in err and "Traceback" not in err
        # Whatever was written is whole: complete snapshots only, no temporaries.
        snapshots = run_dir / "snapshots"
        written = sorted(snapshots.iterdir()) if snapshots.is_dir() else []
        assert [p.name for p in written if p.name.startswith(".")] == []
        for snapshot in written:
            assert (snapshot / "model.zip").is_file() and (snapshot / "snapshot.json").is_file()
