"""What a bake stores: one OpenVDB file per volume, the packed EXR atlas, colour correction, shadow-mask islands, `usdlightvol pack`."""
