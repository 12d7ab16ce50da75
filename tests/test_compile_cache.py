from pathlib import Path

import pytest

from ddpg_jax import compile_cache


def test_cache_dir_precedence(monkeypatch, tmp_path):
    for name in ("DDPG_JAX_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compile_cache.cache_dir() == tmp_path / ".cache" / "ddpg_jax" / "jax-compilation-cache"
    monkeypatch.setenv("XDG_CACHE_HOME", "/xdg")
    assert compile_cache.cache_dir() == Path("/xdg/ddpg_jax/jax-compilation-cache")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/jax")
    assert compile_cache.cache_dir() == Path("/jax")
    monkeypatch.setenv("DDPG_JAX_CACHE_DIR", "/mine")
    assert compile_cache.cache_dir() == Path("/mine")
    assert compile_cache.cache_dir("/flag") == Path("/flag")  # the flag wins
    monkeypatch.setenv("DDPG_JAX_CACHE_DIR", "off")
    assert compile_cache.cache_dir() is None and compile_cache.enable() is None
    assert compile_cache.cache_dir("OFF") is None


def test_an_unusable_cache_directory_is_a_warning_not_an_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.warns(UserWarning, match="cannot be created"):
        assert compile_cache.enable(blocker / "cache") is None


class _Enabled(Exception):
    pass


@pytest.mark.parametrize("argv", [["parity", "--steps", "1"], ["robustness", "runs/a"], ["evaluate", "runs/a"]])
def test_the_commands_that_compile_take_the_cache_flag(monkeypatch, argv):
    from ddpg_jax.cli import main

    seen = []

    def enable(override=None):
        seen.append(override)
        raise _Enabled  # stop before the command's work: the flag reached the cache

    monkeypatch.setattr(compile_cache, "enable", enable)
    with pytest.raises(_Enabled):
        main([*argv, "--compile-cache", "/some/dir"])
    assert seen == ["/some/dir"]
