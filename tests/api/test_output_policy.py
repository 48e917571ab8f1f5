"""One output policy for every command that writes (bake -o, preview, slices, export-runtime):
never through a symbolic link, never onto a file the command reads (the stage's layers, its atlas
and VDBs); refused in one line, nothing changed (issue 22, items 1 and 2)."""

import os
from pathlib import Path

import pytest

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("baked")
    st = new_stage(str(folder / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    (folder / "tiny.usda").write_text("#usda 1.0\n")
    usdlightvol.bake(str(folder / "s.usda"), output=str(folder / "out.usda"), samples=8)
    return folder


def _tree(folder: Path) -> dict:
    return {p.name: (p.is_symlink(), p.read_bytes() if p.is_file() else None) for p in sorted(folder.iterdir())}


def _refused(capsys, folder, *args) -> str:
    before = _tree(folder)
    rc = cli.main([str(a) for a in args])
    err = capsys.readouterr().err.strip()
    assert rc == cli.EXIT_ERROR, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err
    assert _tree(folder) == before
    return err


@pytest.fixture
def link(baked):
    made = []

    def make(name, target):
        path = baked / name
        os.symlink(target, path)
        made.append(path)
        return path

    yield make
    for p in made:
        p.unlink()


def test_preview_onto_the_bakes_atlas_is_refused(baked, capsys):
    err = _refused(capsys, baked, "preview", baked / "out.usda", "-o", baked / "out.lightvolumes.exr")
    assert "the preview would replace" in err and "which this command reads" in err


def test_preview_through_a_link_onto_a_stage_is_refused(baked, capsys, link):
    png = link("link.png", "tiny.usda")
    err = _refused(capsys, baked, "preview", baked / "out.usda", "-o", png)
    assert err.endswith(
        "link.png: the preview is a symbolic link (to tiny.usda); outputs are never written through a link: name a new file"
    )


def test_export_through_a_link_onto_the_baked_layer_is_refused(baked, capsys, link):
    js = link("link.json", "out.usda")
    err = _refused(capsys, baked, "export-runtime", baked / "out.usda", "-o", js)
    assert "link.json: the runtime export is a symbolic link (to out.usda)" in err


def test_bake_output_through_a_link_is_refused(baked, capsys, link):
    out = link("other.usda", "tiny.usda")
    err = _refused(capsys, baked, "bake", baked / "s.usda", "-o", out, "--samples", "8", "-q")
    assert "other.usda: the output is a symbolic link (to tiny.usda)" in err


def test_slices_through_a_link_write_nothing(baked, capsys, link):
    link("v.L1dir.png", "tiny.usda")
    err = _refused(capsys, baked, "slices", baked / "out.usda", "-o", baked / "v")
    assert "v.L1dir.png: the slice is a symbolic link (to tiny.usda)" in err
    assert not (baked / "v.L0.png").exists()  # all three or none


def test_outputs_that_break_no_rule_are_written(baked, capsys):
    for args in (
        ["preview", baked / "out.usda", "-o", baked / "p.png"],
        ["export-runtime", baked / "out.usda", "-o", baked / "e.json"],
        ["slices", baked / "out.usda", "-o", baked / "w"],
    ):
        assert cli.main([str(a) for a in args]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert all((baked / n).stat().st_size > 0 for n in ("p.png", "e.json", "w.L0.png", "w.L1dir.png", "w.validity.png"))
