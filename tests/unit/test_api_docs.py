"""Every Python example of docs/api.md and README.md runs as written (tiny budgets).

The blocks are extracted from the Markdown (```python fences) and executed one by one, each
in a fresh namespace, so the documentation cannot drift from the code.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2]
DOCS = ("docs/api.md", "README.md")
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a Markdown text, in order."""
    return [m.group(1) for m in FENCE.finditer(text)]


def _examples() -> list[tuple[str, int, str]]:
    out = []
    for doc in DOCS:
        for i, code in enumerate(python_blocks((ROOT / doc).read_text())):
            out.append((doc, i, code))
    return out


EXAMPLES = _examples()


def test_extractor_finds_the_documented_examples() -> None:
    assert python_blocks("x\n```python\na = 1\n```\n```bash\nb\n```\n") == ["a = 1\n"]
    api = [e for e in EXAMPLES if e[0] == "docs/api.md"]
    assert len(api) >= 4  # offline comparison, trainer, planning, new env
    assert "docs/api.md" in (ROOT / "README.md").read_text()  # the README links the page


@pytest.mark.parametrize(
    ("doc", "index", "code"), EXAMPLES, ids=[f"{d}#{i}" for d, i, _ in EXAMPLES]
)
def test_documented_example_runs(doc: str, index: int, code: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # an example that writes files writes them here
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, f"{doc}[python block {index}]", "exec"), {"__name__": "__docs__"})
    printed = out.getvalue()
    assert printed.strip(), f"{doc} block {index} printed nothing"
    if "ID accuracy" in code and "OOD accuracy" in code:  # the offline comparison
        lines = [x for x in printed.splitlines() if "OOD accuracy" in x]
        assert [x.split()[0] for x in lines] == ["fcdl", "ncd", "mlp"]
        for line in lines:
            accs = [float(w) for w in re.findall(r"\d\.\d{3}", line)]
            assert len(accs) == 2 and all(0.0 <= a <= 1.0 for a in accs)
