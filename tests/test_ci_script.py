"""CI runs exactly the test command the README gives a new user."""

from conftest import REPO


def readme_test_command() -> str:
    lines = (REPO / "README.md").read_text().splitlines()
    marker = next(k for k, line in enumerate(lines) if line.startswith("<!-- test-command"))
    fence = next(k for k in range(marker, len(lines)) if lines[k].startswith("```bash"))
    return lines[fence + 1].strip()


def test_ci_runs_the_readme_test_command():
    command = readme_test_command()
    assert "pytest" in command
    ci_lines = [line.strip() for line in (REPO / ".ci" / "run").read_text().splitlines()]
    assert command in ci_lines, f".ci/run does not run the README's command: {command}"
    assert "export GBDB_STRICT=1" in ci_lines
