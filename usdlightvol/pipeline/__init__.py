"""The bake: the pipeline, the one assembly of scene -> tracer -> integrator -> cache, work units, engines, incremental re-bake, shadow masks."""
