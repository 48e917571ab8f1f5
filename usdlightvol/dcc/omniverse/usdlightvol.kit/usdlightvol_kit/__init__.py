from .extension import LightVolumeExtension  # noqa: F401
