"""benchmarks/gpu_suite.sh, the GPU measurements' driver, is only ever run on a
machine this suite never sees: what can be checked here is that it parses, that
its usage lists exactly the parts it defines, that it refuses an unknown part by
naming the known ones, and that every script it calls exists."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "benchmarks" / "gpu_suite.sh"


def parts():
    text = SUITE.read_text()
    defined = set(re.findall(r"^part_(\w+)\(\)", text, re.M))
    listed = set(re.findall(r"^#   benchmarks/gpu_suite\.sh (\w+) +#", text, re.M))
    return text, defined, listed


def test_usage_lists_exactly_the_defined_parts():
    _, defined, listed = parts()
    assert defined, "no part_* function found"
    assert defined == listed, (
        f"defined, not in the usage: {sorted(defined - listed)}; "
        f"in the usage, not defined: {sorted(listed - defined)}"
    )


def test_it_parses_and_refuses_an_unknown_part(tmp_path):
    subprocess.run(["bash", "-n", str(SUITE)], check=True)
    _, defined, _ = parts()
    r = subprocess.run(
        ["bash", str(SUITE), "no_such_part"],
        cwd=ROOT,
        env={"PATH": "/usr/bin:/bin", "OUT": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode != 0
    assert "unknown part: no_such_part" in r.stderr
    named = set(r.stderr.split("(one of: ", 1)[1].split(")", 1)[0].split())
    assert named == defined


def test_every_script_it_runs_exists():
    text, _, _ = parts()
    scripts = set(re.findall(r"python (\S+\.py)", text))
    assert "train.py" in scripts and "benchmarks/reproduce.py" in scripts
    missing = sorted(s for s in scripts if not (ROOT / s).is_file())
    assert not missing, f"gpu_suite.sh runs scripts that do not exist: {missing}"
