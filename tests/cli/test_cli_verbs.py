"""The `contactflow` verbs: every verb is listed, only the one run is imported, the demo-model
recipe steps run through the command, and a missing optional extra names what to install."""

import importlib
import logging
import sys

import pytest

from contactflow.cli import main as cli_main
from contactflow.cli.main import main
from contactflow.cli.verbs import VERBS, verb_module
from contactflow.model.world_model import ContactFlowWorldModel


def test_every_verb_has_a_module_that_registers_it():
    for verb in VERBS:
        module = importlib.import_module(verb_module(verb))
        assert callable(module.register), verb


def test_help_lists_every_verb(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(verb in out for verb in VERBS)


def test_a_missing_optional_dependency_names_the_extra(monkeypatch, capsys):
    def fail(name):
        raise ModuleNotFoundError("No module named 'diffusers'", name="diffusers")

    monkeypatch.setattr(cli_main.importlib, "import_module", fail)
    assert main(["train", "tiny"]) == 2
    err = capsys.readouterr().err
    assert "diffusers" in err and "contactflow[model]" in err


def test_demo_model_package_runs_through_the_command(tmp_path, capsys):
    ContactFlowWorldModel.from_preset("tiny", seed=0).save_pretrained(tmp_path / "final")
    assert main(["demo-model", "package", "--final", str(tmp_path / "final"), "--dest", str(tmp_path / "pkg")]) == 0
    assert str(tmp_path / "pkg") in capsys.readouterr().out
    back = ContactFlowWorldModel.from_pretrained(tmp_path / "pkg")
    assert str(back.transformer.proj_out.weight.dtype) == "torch.float32"  # stored half, loaded float32


def test_verbose_sends_the_library_log_to_stderr(capsys):
    cli_main.configure_logging(1)
    logging.getLogger("contactflow.model.train").info("resumed from somewhere")
    logging.getLogger("contactflow.model.train").debug("not shown at -v")
    err = capsys.readouterr().err
    assert "resumed from somewhere" in err and "not shown" not in err
    cli_main.configure_logging(0)
    logging.getLogger("contactflow.model.train").info("quiet now")
    assert "quiet now" not in capsys.readouterr().err
    assert sum(isinstance(h, cli_main._StderrHandler) for h in logging.getLogger("contactflow").handlers) == 1
    assert sys.stderr  # the handler writes to whatever stderr is current (pytest swaps it per test)
