"""Shared fixtures of the urcem Python tests (run by scripts/test inside the venv, after the cargo build)."""

import contextlib
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def urcem_bin() -> Path:
    """The `urcem` binary of the same build (scripts/test builds it with the ci profile first)."""
    p = Path(os.environ.get("URCEM_BIN", Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "ci" / "urcem"))
    if not p.is_file():
        pytest.fail(f"{p} is missing: build it first (cargo build --workspace --bins --profile ci)")
    return p


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    # Scene names resolve in the repository's config/ (whatever the caller's working directory).
    monkeypatch.setenv("URCEM_CONFIG_DIR", str(REPO / "config"))


def wait_until(what, timeout, cond, every=0.02):
    """Polls ``cond`` until it returns something true (returned), failing the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


@contextlib.contextmanager
def up_stack(urcem_bin: Path, scene: str, bind: str):
    """`urcem up --sim --scene SCENE --bind BIND` in a domain of its own until the block ends: (domain, out dir)."""
    from urcem.live import Controller, UrcemError

    domain = f"py{scene.replace('_', '')}{os.getpid()}"
    out = Path(tempfile.mkdtemp(prefix=f"urcem-py-{scene}-"))
    env = dict(os.environ, RUST_LOG="warn", URCEM_CONFIG_DIR=str(REPO / "config"))
    args = [str(urcem_bin), "up", "--sim", "--quiet", "--no-record", "--scene", scene, "--bind", bind]
    child = subprocess.Popen(
        [*args, "--domain", domain, "--out", str(out)],
        cwd=REPO,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )
    try:
        arm = Controller(domain)

        def answers():
            if child.poll() is not None:
                pytest.fail(f"urcem up exited with {child.returncode}; logs in {out}")
            try:
                return arm.status()
            except UrcemError:
                return None

        wait_until("urcem up to publish its task status", 60, answers)
        del arm
        yield domain, out
    finally:
        child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=20)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
