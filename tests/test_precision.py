"""The precision policy, checked in a fresh interpreter per package (this process already has x64
on, from conftest): importing any one of reachset, nbody or sweeps gives float64; REACHSET_X64=0
leaves JAX's default (float32); anything else is refused. Also: importing MJX prints no "Failed
to import warp" noise."""

import os
import subprocess
import sys
import textwrap

import pytest

from tests.tiers import slow

PACKAGES = ["reachset", "nbody", "sweeps"]

# The decoupling of a coupled 3-DOF arm: in float32 Q^T K Q = I holds only to ~5e-7.
DECOUPLE = """
import numpy as np
import nbody
M = np.array([[2.0, 0.3, 0.1], [0.3, 1.5, 0.2], [0.1, 0.2, 0.8]])
K = np.diag([200.0, 150.0, 100.0])
Q, m_q = nbody.decouple(M, K)
print("Q", Q.dtype, m_q.dtype)
Q = np.asarray(Q, dtype=np.float64)
print("residual", np.abs(Q.T @ K @ Q - np.eye(3)).max())
"""


def run_fresh(code: str, **env) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k not in ("REACHSET_X64", "JAX_ENABLE_X64")}
    environ.update(env)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=environ,
        timeout=300,
    )


@pytest.mark.parametrize("package", PACKAGES)
def test_import_alone_gives_float64(package):
    code = textwrap.dedent(f"""
        import {package}
        import jax, jax.numpy as jnp
        print("dtype", jnp.zeros(1).dtype, jnp.asarray(1.0).dtype, jax.config.jax_enable_x64)
        """)
    if package == "nbody":
        code += DECOUPLE
    result = run_fresh(code)
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert lines.pop("dtype").split() == ["float64", "float64", "True"]
    if package == "nbody":
        assert lines["Q"].split() == ["float64", "float64"]
        assert float(lines["residual"]) < 1e-13


@slow  # a fresh interpreter
def test_opt_out_leaves_jax_default():
    """REACHSET_X64=0: JAX's default, float32; the same decoupling is then visibly less accurate
    (the control for the test above: what the policy fixes)."""
    result = run_fresh("import sweeps, nbody, reachset" + DECOUPLE, REACHSET_X64="0")
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert lines["Q"].split() == ["float32", "float32"]
    assert 1e-9 < float(lines["residual"]) < 1e-4


@slow  # a fresh interpreter
def test_turning_x64_off_after_import():
    """The documented alternative: switch it off after the import, before any array is made."""
    result = run_fresh("""
        import nbody
        import jax, jax.numpy as jnp
        jax.config.update("jax_enable_x64", False)
        print(jnp.zeros(1).dtype)
        """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["float32"]


@pytest.mark.parametrize("value", ["1", "true", "ON", " yes ", "", "0", "false", "Off", "no"])
def test_opt_out_values(value, monkeypatch):
    from reachset import _precision

    monkeypatch.setenv("REACHSET_X64", value)
    assert _precision.wanted() is (value.strip().lower() not in ("0", "false", "off", "no"))


@pytest.mark.parametrize("value", ["2", "maybe", "float32"])
def test_bad_opt_out_value_is_refused(value, monkeypatch):
    from reachset import _precision

    monkeypatch.setenv("REACHSET_X64", value)
    with pytest.raises(ValueError, match="REACHSET_X64 must be 1"):
        _precision.wanted()


@slow  # a fresh interpreter importing MJX (~7 s)
def test_no_warp_noise():
    """MJX prints "Failed to import warp" twice on import unless nbody's finder catches it: via
    the console script's imports, nbody.simulate and a direct `from mujoco import mjx`."""
    result = run_fresh("""
        from sweeps.cli import main
        import nbody.simulate
        from mujoco import mjx
        print("done")
        """)
    assert result.returncode == 0, result.stderr
    assert "warp" not in result.stdout + result.stderr
    assert result.stdout.strip() == "done"
