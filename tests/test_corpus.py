"""Every file of the corpus gets its documented answer (see tests/corpus.py and the README)."""

from __future__ import annotations

import json

import pytest

from .corpus import build


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    directory = tmp_path_factory.mktemp("corpus")
    return directory, {case.name: case for case in build(directory)}


def _names():
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        return [case.name for case in build(Path(tmp))]


@pytest.mark.parametrize("name", _names())
def test_corpus_file_gets_its_documented_answer(run, corpus, name):
    directory, cases = corpus
    case = cases[name]
    before = (directory / name).read_bytes()
    code, out, err = run("quality", directory / name, "--json", *case.args)
    assert code == case.code, err
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("meshsmooth: error:") and "Traceback" not in err
        assert name in lines[0]  # a batch run must tell which file failed
        assert case.fragment in err
        out_file = directory / f"{name}.out.vtu"
        assert run("smooth", directory / name, out_file, "-q", *case.args)[0] == 2
        assert not out_file.exists()
    else:
        data = json.loads(out)
        if case.inverted is not None:
            assert data["inverted"] == case.inverted
        if case.fragment:
            _, _, warnings = run("quality", directory / name, *case.args)
            assert case.fragment in warnings
    assert (directory / name).read_bytes() == before  # the input is never touched
