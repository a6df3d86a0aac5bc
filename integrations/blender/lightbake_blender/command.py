"""Finding and checking the lightbake command, and the arguments of a bake. No bpy."""

from __future__ import annotations

import os
import shutil
import subprocess

INSTALL_HINT = ("install it in a venv: python3 -m venv ~/lightbake-venv && ~/lightbake-venv/bin/pip install lightbake "
                "(or `pip install .` in a lightbake checkout), then set the add-on's path to ~/lightbake-venv/bin/lightbake")
_checked: dict = {}  # path -> (mtime, (ok, message))


def child_environment() -> dict:
    """The environment for lightbake's process: Blender's own, without what points Python at
    Blender's interpreter (a venv's lightbake has its own)."""
    env = dict(os.environ)
    for key in ("PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP"):
        env.pop(key, None)
    return env


def find(path: str) -> str | None:
    """The command to run: `path` if set (a file), else `lightbake` on PATH; None if neither."""
    path = (path or "").strip()
    if path:
        path = os.path.expanduser(path)
        return path if os.path.isfile(path) else None
    return shutil.which("lightbake")


def check(path: str) -> tuple:
    """(command or None, message): whether the command runs and is new enough (its bake has
    --progress json, issue 27). The message says the version, or what is wrong and how to install."""
    command = find(path)
    if command is None:
        where = f"{path!r} is not a file" if (path or "").strip() else "lightbake is not on PATH"
        return None, f"{where}: {INSTALL_HINT}"
    try:
        mtime = os.path.getmtime(command)
    except OSError:
        mtime = None
    hit = _checked.get(command)
    if hit and hit[0] == mtime:
        return hit[1]
    try:
        version = subprocess.run([command, "--version"], capture_output=True, text=True, timeout=60,
                                 env=child_environment())
        helptext = subprocess.run([command, "bake", "--help"], capture_output=True, text=True, timeout=60,
                                  env=child_environment())
    except (OSError, subprocess.SubprocessError) as e:
        result = (None, f"{command} does not run ({e}): {INSTALL_HINT}")
    else:
        line = (version.stdout or version.stderr).strip().splitlines()
        name = line[0] if line else "lightbake (version unknown)"
        if version.returncode != 0 or not name.startswith("lightbake"):
            result = (None, f"{command} is not lightbake ({name!r}): {INSTALL_HINT}")
        elif "--progress" not in helptext.stdout:
            result = (None, f"{name} at {command} is too old (its bake has no --progress json): upgrade it, "
                            f"{INSTALL_HINT}")
        else:
            result = (command, f"{name} at {command}")
    _checked[command] = (mtime, result)
    return result


def bake_arguments(settings: dict) -> list:
    """lightbake bake's flags for the scene panel's settings (a dict of the panel's values)."""
    args = ["--quality", settings["quality"]]
    if settings["size_mode"] == "TEXEL_SIZE":
        args += ["--texel-size", f"{settings['texel_size']:g}"]
    else:
        args += ["--resolution", str(settings["resolution"])]
    if settings.get("join_creases"):
        args.append("--join-creases")
    if settings.get("packing") == "XATLAS":  # footprints are lightbake's default
        args += ["--packing", "xatlas"]
    if settings["directional"]:
        args.append("--directional")
    if settings["ao"]:
        args += ["--ao", f"{settings['ao_distance']:g}"]
    if settings["probes"] == "AUTO":
        args += ["--probes", "auto"]
    elif settings["probes"] == "SPACING":
        args += ["--probes", f"{settings['probe_spacing']:g}"]
    args += ["--seed", str(settings["seed"])]
    extra = settings.get("extra_arguments", "").strip()
    if extra:
        import shlex
        args += shlex.split(extra)
    return args
