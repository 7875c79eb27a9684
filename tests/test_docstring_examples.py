"""The code in the docstrings runs: the API reference of the documentation site shows it.

Every module that ``docs/api.md`` renders (its ``::: module`` lines) is searched, with the public
classes, functions, methods and properties it defines or exports: each ``>>>`` example runs as a
doctest (its printed output must match), and each fenced ```` ```python ```` block runs with
``gymnasium`` (also as ``gym``) and ``oasmc_gym`` imported.
"""

from __future__ import annotations

import doctest
import importlib
import inspect
import re
import textwrap
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODULES = re.findall(r"^::: (\S+)\s*$", (ROOT / "docs" / "api.md").read_text(encoding="utf-8"), re.MULTILINE)
_FENCE = re.compile(r"^[ \t]*```python\n(?P<code>.*?)^[ \t]*```$", re.MULTILINE | re.DOTALL)


def _documented(module_name: str) -> list[tuple[str, str]]:
    """(qualified name, docstring) of the module and of every public object the reference shows."""
    mod = importlib.import_module(module_name)
    out: dict[int, tuple[str, str]] = {}

    def visit(name: str, obj: Any) -> None:
        if id(obj) in out:
            return
        out[id(obj)] = (name, inspect.getdoc(obj) or "")
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__init__":
                    continue
                target = member.fget if isinstance(member, property) else member
                if inspect.isfunction(target) or isinstance(target, (classmethod, staticmethod)):
                    visit(f"{name}.{attr}", getattr(target, "__func__", target))

    visit(module_name, mod)
    names = getattr(mod, "__all__", None) or [n for n in vars(mod) if not n.startswith("_")]
    for n in names:
        obj = getattr(mod, n, None)
        if (inspect.isclass(obj) or inspect.isfunction(obj)) and str(obj.__module__).startswith("oasmc_gym"):
            visit(f"{module_name}.{n}", obj)
    return [v for v in out.values() if v[1]]


def test_the_reference_documents_modules() -> None:
    assert {"oasmc_gym", "oasmc_gym.control", "oasmc_gym.bench.claims"} <= set(MODULES)


@pytest.mark.parametrize("module_name", MODULES)
def test_docstring_examples_run(module_name: str) -> None:
    pytest.importorskip("stable_baselines3")  # oasmc_gym.sb3's example builds a PPO model
    import gymnasium

    import oasmc_gym

    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    parser = doctest.DocTestParser()
    failures = []
    for name, doc in _documented(module_name):
        globs = {"gymnasium": gymnasium, "gym": gymnasium, "oasmc_gym": oasmc_gym}
        test = parser.get_doctest(doc, globs, name, None, 0)
        if test.examples:
            result = runner.run(test, out=lambda text, name=name: failures.append(f"{name}:\n{text}"))
            assert result.attempted == len(test.examples)
        for m in _FENCE.finditer(doc):
            try:
                exec(compile(textwrap.dedent(m.group("code")), f"<docstring of {name}>", "exec"), dict(globs))
            except Exception as exc:
                failures.append(f"{name}: a python block raised {exc!r}")
    assert not failures, "\n".join(failures)


def test_the_docstring_examples_are_found() -> None:
    """The search above sees the known examples (so an empty search cannot pass for a green one)."""
    parser = doctest.DocTestParser()
    found = {
        name: (len(parser.get_examples(doc)), len(_FENCE.findall(doc))) for m in MODULES for name, doc in _documented(m)
    }
    assert found["oasmc_gym.control"][0] >= 3 and found["oasmc_gym.agents.evaluate"][0] >= 3
    assert found["oasmc_gym.OasmcPendulumEnv"][1] == 1 and found["oasmc_gym.OasmcCartPoleEnv"][1] == 1
