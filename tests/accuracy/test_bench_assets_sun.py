"""bench/assets.py lights an asset without lights as intended (issue 24, item 7): its sun gives
E = 3 on a surface facing it, so a probe in open space under it reads E(n)/pi of order 1 (before,
without normalize, about 7e-4 of that)."""

import numpy as np

import usdlightvol
from tests.support.bench import load
from tests.support.scenes import new_stage, volume

assets = load("assets")


def test_the_bench_sun_gives_the_irradiance_it_says(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    volume(st, "/World/Vol", size=(0.2, 0.2, 0.2), resolution=(1, 1, 1))
    assets.add_sun(st, "/World/Sun")
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "s.usda"), samples=64)
    L0 = float(np.mean(result.volumes[0].mean_L0))
    # a distant light of irradiance E: L0 = E / (4 pi) (the mean over all normals of E cos+ / pi)
    assert abs(L0 - 3.0 / (4.0 * np.pi)) < 0.01 * 3.0 / (4.0 * np.pi)
