"""Every example runs headless as a smoke test (a few steps)."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize(
    ("script", "arguments", "expected"),
    [
        ("hqp_strict_priorities.py", ["--headless"], "x = [0.2 0.5 0.3]"),
        ("three_pa10_algorithm2.py", ["--headless", "--steps", "30"], "after 30 iterations"),
        ("single_arm_tasks.py", ["--headless", "--steps", "30"], "after 30 steps"),
        ("custom_system.py", ["--headless", "--steps", "40"], "after 40 iterations"),
        ("panda_reaching.py", ["--headless", "--steps", "150"], "closest approach to the ball"),
        ("ur5_trajectory.py", ["--headless", "--steps", "60"], "after 60 steps: tracking error"),
        ("dual_panda_relative.py", ["--headless", "--steps", "40"], "after 40 steps: lead hand"),
        ("talos_arms.py", ["--headless", "--steps", "20"], "after 20 steps: hands"),
    ],
)
def test_example_runs(script, arguments, expected):
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *arguments],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert expected in result.stdout
