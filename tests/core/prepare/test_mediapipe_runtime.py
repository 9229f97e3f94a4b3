"""MediaPipe is optional: core imports without it, prepare says how to install it."""

from tests.helpers import run_python


def test_missing_mediapipe_is_a_config_error():
    result = run_python("""
        from d3human_addon.core.errors import ConfigError
        import d3human_addon.core.prepare.pipeline  # importable without mediapipe
        from d3human_addon.core.prepare.mediapipe_runtime import load_solutions
        try:
            load_solutions()
        except ConfigError as exc:
            print("CONFIG:", exc)
    """, blocked=("mediapipe",))
    assert result.returncode == 0, result.stderr
    assert "CONFIG:" in result.stdout and "requirements-nodeps.txt" in result.stdout


def test_matplotlib_placeholder_is_removed():
    result = run_python("""
        import importlib.util, sys
        from d3human_addon.core.prepare.mediapipe_runtime import load_solutions
        had = importlib.util.find_spec("matplotlib") is not None
        s = load_solutions()
        print("OK", s.version, had or "matplotlib" not in sys.modules)
    """)
    if "ConfigError" in result.stderr:
        import pytest
        pytest.skip("MediaPipe unavailable")
    assert result.returncode == 0, result.stderr
    assert "OK 0.10." in result.stdout and result.stdout.strip().endswith("True")
