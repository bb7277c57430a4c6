"""``sweep.toml``: the exact command, the base scene and the grid, so ``--resume DIR`` can finish a sweep."""
from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ..core.errors import SceneError
from ..core.scene import scene_from_dict, scene_to_dict
from .grid import Parameter

MANIFEST = "sweep.toml"


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _table(lines, name, data):
    simple = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_tables(v)}
    lines.append(f"\n[{name}]")
    lines.extend(f"{k} = {_value(v)}" for k, v in simple.items())
    for k, v in data.items():
        if isinstance(v, dict):
            _table(lines, f"{name}.{k}", v)
        elif _is_tables(v):
            for item in v:
                lines.append(f"\n[[{name}.{k}]]")
                lines.extend(f"{ik} = {_value(iv)}" for ik, iv in item.items())


def _is_tables(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def write_manifest(out_dir, *, command, argv, scene, parameters, options) -> None:
    sweep = {"command": command, "argv": list(argv),
             "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
             "points": 1, **options}
    for p in parameters:
        sweep["points"] *= len(p.values)
    sweep["vary"] = [{"name": p.name, "keys": list(p.keys), "spec": p.spec,
                      "values": [list(v) if isinstance(v, tuple) else v for v in p.values]}
                     for p in parameters]
    lines = ["# softbody sweep: the command, its grid and its base scene (softbody sweep --resume DIR)"]
    _table(lines, "sweep", sweep)
    _table(lines, "scene", scene_to_dict(scene))
    (Path(out_dir) / MANIFEST).write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_manifest(out_dir) -> dict:
    """``{"scene", "parameters", "options", "command", "argv"}``; ``SceneError`` if it is not a sweep."""
    path = Path(out_dir) / MANIFEST
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError:
        raise SceneError(f"--resume: {str(out_dir)!r} holds no {MANIFEST} (not a sweep folder)") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"--resume: {path} is not valid TOML ({exc})") from None
    try:
        sweep = data["sweep"]
        scene = scene_from_dict(data["scene"])
        parameters = [Parameter(v["name"], tuple(v["keys"]), v["spec"],
                                tuple(tuple(x) if isinstance(x, list) else x for x in v["values"]))
                      for v in sweep["vary"]]
    except (KeyError, TypeError) as exc:
        raise SceneError(f"--resume: {path} is missing {exc} (not written by softbody sweep)") from None
    except SceneError as exc:
        raise SceneError(f"--resume: {path}: scene: {exc}") from None
    options = {k: v for k, v in sweep.items() if k not in ("command", "argv", "created", "points", "vary")}
    return {"scene": scene, "parameters": parameters, "options": options,
            "command": sweep.get("command", ""), "argv": sweep.get("argv", [])}
