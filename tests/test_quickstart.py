"""The README's Quick start is what CI runs: its two command lines appear verbatim in ``.ci/run``.

If someone edits either the README's lines or CI's, this fails, so a green CI always means that the
install a user copies from the README passes the test command a user copies from it.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands(readme: str) -> list[str]:
    """The command lines of the first ```bash block under the README's ``## Quick start`` heading."""
    section = re.search(r"^## Quick start\n(.*?)(?=^## |\Z)", readme, flags=re.M | re.S)
    assert section, "README.md has no '## Quick start' section"
    block = re.search(r"^```bash\n(.*?)^```", section.group(1), flags=re.M | re.S)
    assert block, "README.md's Quick start has no ```bash block"
    return [line for line in block.group(1).splitlines() if line.strip() and not line.lstrip().startswith("#")]


def test_quick_start_is_two_commands_install_then_test():
    install, test = quick_start_commands((ROOT / "README.md").read_text())
    assert 'pip install "torch==2.13.0"' in install, "the install line must pin torch's CPU build"
    assert ".[test]" in install
    assert "pytest" in test


def test_ci_runs_the_quick_start_lines_verbatim_and_in_order():
    commands = quick_start_commands((ROOT / "README.md").read_text())
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    positions = []
    for command in commands:
        assert command in ci_lines, f".ci/run does not run the README's Quick start line verbatim: {command!r}"
        positions.append(ci_lines.index(command))
    assert positions == sorted(positions), ".ci/run runs the Quick start lines out of the README's order"


def test_ci_reruns_test_files_that_exist():
    """The extras' second pass names test files; a renamed file must not silently drop out of CI."""
    ci = (ROOT / ".ci" / "run").read_text()
    named = re.findall(r"tests/\S+\.py", ci)
    assert named, ".ci/run's extras pass names no test file"
    for path in named:
        assert (ROOT / path).is_file(), f".ci/run names {path}, which does not exist"


def test_extractor_reads_a_made_up_readme():
    readme = "# x\n\n## Quick start\n\n```bash\n# a comment\npip a\nrun b\n```\n\n```bash\nlater\n```\n## Next\n"
    assert quick_start_commands(readme) == ["pip a", "run b"]
