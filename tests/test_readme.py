"""The README's usage examples run exactly as written, and its set-up commands match CI."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_readme_has_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index, capsys):
    exec(compile(BLOCKS[index], f"README.md[python block {index}]", "exec"), {})
    assert capsys.readouterr().out.strip()


def test_ci_runs_the_readme_test_command():
    bash_blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    assert len(bash_blocks) >= 2
    main_job, test_cmd = bash_blocks[0].strip(), bash_blocks[1].strip()
    assert "fpd_control paper" in main_job
    assert test_cmd in (ROOT / ".ci" / "run").read_text()


@pytest.mark.slow
def test_readme_sample_of_the_paper_table_is_current(tmp_path):
    """The README's sample of `python -m fpd_control paper` is what the command prints
    (all columns but the design time, which varies)."""
    import io
    import re as re_

    from fpd_control import cli

    (sample,) = [
        b for b in re.findall(r"```text\n(.*?)```", README, flags=re.S) if "settling [steps]" in b
    ]
    out = io.StringIO()
    cli.run_paper(out=str(tmp_path), dpi=20, stream=out)

    def rows(text):
        cells = [
            re_.split(r"\s{2,}", line.strip())
            for line in text.splitlines()
            if line.startswith(("global FPD", "distributed FPD"))
        ]
        return [r[:6] + r[7:] for r in cells]

    assert len(rows(sample)) == 3
    assert rows(sample) == rows(out.getvalue())
    header = [line for line in sample.splitlines() if line.startswith("design ")]
    assert header and header[0] in out.getvalue()


def test_readme_says_what_is_the_papers():
    # the paper prints no gain: the README must not call one "the paper's"
    assert "the paper's C = -K" not in README and "paper's gain" not in README
    assert "gain of eqs (22)-(23) for the paper's example data" in README
