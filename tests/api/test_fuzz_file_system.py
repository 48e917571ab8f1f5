"""Every subcommand against random file-system states (issue 22, requirement 8): outputs that are
symbolic links (to the stage, its atlas, a missing file, a loop), read-only or missing files,
folders where files should be, a same-stem layer beside the stage; whatever happens, no file but
the command's own outputs changes, and the command ends with a known exit code and one line."""

import os
import random
import shutil
import stat
from pathlib import Path

import pytest

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli

EXITS = {cli.EXIT_OK, cli.EXIT_ERROR, cli.EXIT_USAGE, cli.EXIT_BUSY}


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A folder with a stage s.usda baked in place, and a plain layer."""
    folder = tmp_path_factory.mktemp("base")
    st = new_stage(str(folder / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    usdlightvol.bake(str(folder / "s.usda"), samples=8)
    (folder / "plain.usda").write_text("#usda 1.0\n")
    return folder


def _state(folder: Path) -> dict[str, tuple]:
    """Every entry: (kind, link target or bytes, mode)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p), None)
        elif p.is_dir():
            out[rel] = ("dir", None, stat.S_IMODE(p.stat().st_mode))
        else:
            out[rel] = ("file", p.read_bytes(), stat.S_IMODE(p.stat().st_mode))
    return out


def _scramble(folder: Path, rng: random.Random, name: str) -> None:
    """Put something awkward at `name` (the output the command is given) and around it."""
    path = folder / name
    choice = rng.choice(["link-stage", "link-atlas", "link-missing", "loop", "read-only", "folder", "none"])
    if choice == "link-stage":
        os.symlink("s.usda", path)
    elif choice == "link-atlas":
        os.symlink("s.lightvolumes.exr", path)
    elif choice == "link-missing":
        os.symlink("nowhere/x", path)
    elif choice == "loop":
        os.symlink(name, path)
    elif choice == "read-only":
        path.write_text("keep me\n")
        path.chmod(0o444)
    elif choice == "folder":
        path.mkdir()
    if rng.random() < 0.3:  # a same-stem layer beside the stage
        shutil.copy(folder / "s.usda", folder / "s.usdc.usda")
    if rng.random() < 0.2:  # a data file of the stage gone
        (folder / "s.World_Vol.vdb").unlink()
    if rng.random() < 0.2:  # the stage read-only
        (folder / "s.usda").chmod(0o444)


def _command(folder: Path, rng: random.Random, name: str) -> tuple[list[str], set[str]]:
    """A random subcommand writing to `name`, and the names it may change."""
    stem = name.rsplit(".", 1)[0]
    kind = rng.choice(["bake-o", "bake", "preview", "slices", "export", "pack", "info"])
    stage = str(folder / "s.usda")
    if kind == "bake-o":
        out = f"{stem}.usda" if rng.random() < 0.5 else name
        return ["bake", stage, "-o", str(folder / out), "--samples", "8", "-q"], {
            out,
            f"{stem}.lightvolumes.exr",
            f"{stem}.World_Vol.vdb",
        } | {
            f"{out}.lightvolumes.exr",
            f"{out}.World_Vol.vdb",
        }
    if kind == "bake":
        return ["bake", stage, "--samples", "8", "--force", "-q"], {"s.usda", "s.lightvolumes.exr", "s.World_Vol.vdb"}
    if kind == "preview":
        return ["preview", stage, "-o", str(folder / name), "--size", "16x12"], {name}
    if kind == "slices":
        return ["slices", stage, "-o", str(folder / stem)], {f"{stem}.{q}.png" for q in ("L0", "L1dir", "validity")}
    if kind == "export":
        return ["export-runtime", stage, "-o", str(folder / name)], {name}
    if kind == "pack":
        return ["pack", stage], {"s.usda", "s.lightvolumes.exr"}
    return ["info", stage, "--no-measure"], set()


def _one_case(base: Path, tmp: Path, seed: int, capsys) -> None:
    rng = random.Random(seed)
    folder = tmp / f"case{seed}"
    shutil.copytree(base, folder, symlinks=True)
    name = rng.choice(["out.usda", "out.png", "out.json", "s.usda", "s.lightvolumes.exr", "plain.usda", "x.usdc"])
    if name not in ("s.usda", "s.lightvolumes.exr", "plain.usda"):
        _scramble(folder, rng, name)
    args, own = _command(folder, rng, name)
    before = _state(folder)
    rc = cli.main(args)
    err = capsys.readouterr().err.strip()
    assert rc in EXITS, (seed, args, rc, err)
    assert "Traceback" not in err and "internal error" not in err, (seed, args, err)
    if rc != cli.EXIT_OK:
        assert len(err.splitlines()) == 1, (seed, args, err)
    after = _state(folder)
    changed = {k for k in before.keys() | after.keys() if before.get(k) != after.get(k)}
    assert changed <= own, (seed, args, rc, sorted(changed - own))
    for p in folder.rglob("*"):  # let the tmp folder be removed
        if not p.is_symlink():
            p.chmod(0o755 if p.is_dir() else 0o644)


@pytest.mark.parametrize("seed", range(10))
def test_every_command_touches_only_its_own_outputs(base, tmp_path, capsys, seed):
    _one_case(base, tmp_path, seed, capsys)


@pytest.mark.slow
def test_every_command_touches_only_its_own_outputs_at_scale(base, tmp_path, capsys):
    for seed in range(10, 210):
        _one_case(base, tmp_path, seed, capsys)


def test_bake_onto_an_existing_unrelated_layer(base, tmp_path, capsys):
    """Found by the fuzz: -o naming an existing layer that holds no earlier bake of the stage
    read its missing prims ("internal error: Accessed invalid null prim", exit 70)."""
    folder = tmp_path / "c"
    shutil.copytree(base, folder, symlinks=True)
    rc = cli.main(["bake", str(folder / "s.usda"), "-o", str(folder / "plain.usda"), "--samples", "8", "-q"])
    assert rc == cli.EXIT_OK, capsys.readouterr().err
    assert "s.usda" in (folder / "plain.usda").read_text()  # now the bake's layer, sublayering the stage
