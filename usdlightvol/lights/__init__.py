"""UsdLux lights (radiometry and sampling), the dome map, emissive meshes as lights, the many-light sampler, rays against area lights."""
