"""tests/ is a package: test modules import their helpers as tests.support.* (scenes, stats,
runtime_scenes, glsl_runner, bench) and pytest puts the repository root on sys.path."""
