"""A full disk while the layer is written is a one-line error naming the layer, not "internal
error" (issue 22, item 9: USD's Tf.ErrorException "No space left on device", exit 70)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from pxr import Sdf, Tf

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeError, cli


def _src(folder: Path) -> Path:
    st = new_stage(str(folder / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(4, 4, 4))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "s.usda"


def test_usd_refusing_to_write_the_layer_is_a_clean_error(tmp_path, monkeypatch):
    src = _src(tmp_path)
    before = sorted(os.listdir(tmp_path))

    def full(self, *args, **kwargs):
        raise Tf.ErrorException(
            "\n\tError in 'ArFilesystemWritableAsset::Write' at line 78 in file x.cpp : "
            "'Error occurred writing file: No space left on device'\n\tError in 'Sdf' : 'Failed to write bytes'"
        )

    monkeypatch.setattr(Sdf.Layer, "Export", full)
    with pytest.raises(BakeError) as e:
        usdlightvol.bake(str(src), output=str(tmp_path / "o.usda"), samples=8)
    assert (
        str(e.value)
        == f"{tmp_path / 'o.usda'}: cannot write the layer: Error occurred writing file: No space left on device"
    )
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.slow  # ~20 s: OpenVDB retries its refused writes before it gives up
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="needs root to mount a small tmpfs")
def test_a_really_full_disk(tmp_path, capsys):
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("tmpfs cannot be mounted here")
    try:
        src = _src(disk)  # the disk is then filled to 40 KB short of full: some output does not fit
        filler = disk / "filler"
        free = shutil.disk_usage(disk).free
        filler.write_bytes(b"\0" * max(0, free - 40 * 1024))
        rc = cli.main(["bake", str(src), "-o", str(disk / "o.usda"), "--samples", "8", "-q"])
        err = capsys.readouterr().err.strip()
        assert rc == cli.EXIT_ERROR and len(err.splitlines()) == 1 and "internal error" not in err, err
        assert "No space left on device" in err or "does not read back whole" in err or "cannot write" in err
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "s.usda"]
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)
