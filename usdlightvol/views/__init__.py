"""Pictures and reports for people: previews, the path-traced reference render, voxel slices, USD guides, stage reports."""
