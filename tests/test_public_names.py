"""The old spellings keep working for one release: each warns (DeprecationWarning naming the new spelling) and
gives the very object, or the same result, as the new one."""

import importlib
import json

import numpy as np
import pytest

import camfit

MOVED_TOP = sorted(camfit.__getattr__.moved.items())


@pytest.mark.parametrize("name, where", MOVED_TOP, ids=[n for n, _ in MOVED_TOP])
def test_an_old_top_level_name_warns_and_is_its_subpackages_object(name, where):
    home, spelling = where
    with pytest.warns(DeprecationWarning) as got:
        obj = getattr(camfit, name)
    assert str(got[0].message) == f"camfit.{name} is deprecated at the top level; use {spelling}"
    assert got[0].filename == __file__   # the warning points at the caller's line
    assert obj is getattr(importlib.import_module(home), name)
    assert name not in camfit.__all__


def test_a_new_spelling_is_a_name_of_the_subpackage():
    for name, (home, spelling) in MOVED_TOP:
        sub, _, new = spelling.rpartition(".")
        assert new in importlib.import_module(sub).__all__, spelling


HELPERS = sorted((sub, n, home) for sub in ("calib", "camera")
                 for n, (home, _) in importlib.import_module(f"camfit.{sub}").__getattr__.moved.items())


@pytest.mark.parametrize("sub, name, home", HELPERS, ids=[f"{s}.{n}" for s, n, _ in HELPERS])
def test_a_helper_reached_through_its_subpackage_warns_and_is_its_modules_object(sub, name, home):
    mod = importlib.import_module(f"camfit.{sub}")
    with pytest.warns(DeprecationWarning, match=rf"^camfit\.{sub}\.{name} is deprecated; use "):
        obj = getattr(mod, name)
    assert obj is getattr(importlib.import_module(home), name)
    assert name not in mod.__all__


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        camfit.no_such_name   # noqa: B018
    with pytest.raises(AttributeError):
        camfit.calib.no_such_name   # noqa: B018


def test_cli_fast_warns_and_writes_what_the_default_writes(stereo_9x6_dir, tmp_path, capsys):
    from camfit.cli.main import main

    path = str(stereo_9x6_dir / "corners_9x6_subpix.npz")
    assert main(["calibrate", "--corners", path, "--no-figures", "-o", str(tmp_path / "new")]) == 0
    capsys.readouterr()
    with pytest.warns(DeprecationWarning, match=r"option `--fast` is deprecated; the joint fit is the default "
                                                r"\(`--method joint`\)"):
        assert main(["calibrate", "--corners", path, "--fast", "--no-figures", "-o", str(tmp_path / "old")]) == 0
    assert "warning: option `--fast` is deprecated" in capsys.readouterr().err
    new, old = (json.loads((tmp_path / d / "calibration.json").read_text()) for d in ("new", "old"))
    for key in ("K1", "D1", "K2", "D2", "R", "T", "rms"):
        np.testing.assert_array_equal(np.asarray(old[key]), np.asarray(new[key]), err_msg=key)
