"""Referenced layers whose metersPerUnit or upAxis differ from the stage's are named in warnings."""

from pxr import UsdGeom

from tests.support.scenes import new_stage, quad
from usdlightvol.scene.scene import read_scene


def _layer(path, mpu, up):
    st = new_stage(str(path), mpu=mpu, up=up)
    quad(st, "/Part/Q", (0, 0, 0), 1.0)
    st.SetDefaultPrim(st.GetPrimAtPath("/Part"))
    st.Save()


def test_mixed_units_and_axes_warn_once_per_layer(tmp_path):
    _layer(tmp_path / "inches_z.usda", 0.0254, "Z")
    _layer(tmp_path / "metres_y.usda", 1.0, "Y")
    _layer(tmp_path / "cm_y.usda", 0.01, "Y")
    st = new_stage(str(tmp_path / "root.usda"), mpu=1.0, up="Y")
    for name in ("inches_z", "metres_y", "cm_y"):
        st.DefinePrim(f"/{name}").GetReferences().AddReference(f"./{name}.usda")
        st.DefinePrim(f"/{name}_again").GetReferences().AddReference(f"./{name}.usda")
    warnings = [w for w in read_scene(st).warnings if "from the stage's" in w]
    assert len(warnings) == 2
    inch = next(w for w in warnings if "inches_z.usda" in w)
    assert "metersPerUnit 0.0254 (stage 1) and upAxis Z (stage Y) differ" in inch
    cm = next(w for w in warnings if "cm_y.usda" in w)
    assert "metersPerUnit 0.01 (stage 1) differs" in cm and "upAxis" not in cm
    assert UsdGeom.GetStageMetersPerUnit(st) == 1.0
