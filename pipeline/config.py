"""Run configuration: YAML with line numbers, ``--set`` overrides, and pydantic validation.

A run config is a YAML mapping with two reserved keys and one section per stage::

    input: spot.obj          # relative to the YAML file; omitted -> the bundled example
    name: default            # run directory: out/<name>/
    coarsen:
      target_faces: 1500

Every stage section is validated by the stage's own pydantic model (``extra="forbid"``), so a typo is
an error naming the key, the file, the line, and the nearest valid key.
"""

from __future__ import annotations

import difflib
import json
import re
from dataclasses import dataclass
import stat
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from pipeline.errors import ConfigError, MeshInputError
from pipeline.io import check_mesh_file

RESERVED_KEYS = ("input", "name")
RESERVED_NAMES = ("cache",)            # folders of the output root that are not runs
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+=-]{0,63}")
MAX_CONFIG_BYTES = 1 << 20             # a config is a few hundred bytes; a megabyte is not a config
MAX_YAML_DEPTH = 32                    # nesting of mappings and sequences
MAX_YAML_NODES = 100_000               # values after expanding aliases ("billion laughs" files)


class StageConfig(BaseModel):
    """Base of every stage config model: unknown keys are errors, instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def bundled_path(name: str) -> Path:
    """Path of a file shipped inside the package (``pipeline/data``): the example mesh, the default config."""
    return Path(str(resources.files("pipeline") / "data" / name))


@dataclass(frozen=True)
class RunConfig:
    """A validated run: input mesh path, run name and one validated config model per stage."""

    input: Path
    name: str
    stages: Mapping[str, StageConfig]
    source: str  # the YAML file (or "<default>") the config came from, for messages

    def resolved(self) -> dict:
        """Plain-JSON view of the whole resolved config (defaults filled in), as written to the manifest."""
        out = {"input": str(self.input), "name": self.name}
        for stage, cfg in self.stages.items():
            out[stage] = cfg.model_dump(mode="json")
        return out


def canonical_json(obj: Any) -> str:
    """Canonical JSON (sorted keys, no whitespace): the byte form hashed into cache keys."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


# --------------------------------------------------------------------------- YAML with positions


def _node_lines(node: yaml.Node, path: tuple = (), out: dict | None = None, source: str = "") -> dict:
    """Map every key path in a composed YAML tree to its 1-based line number; a key given twice in
    one mapping is an error (YAML would silently keep the last one)."""
    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        seen = {}
        for key_node, value_node in node.value:
            sub = path + (key_node.value,)
            line = key_node.start_mark.line + 1
            if isinstance(key_node, yaml.ScalarNode) and key_node.value in seen:
                dotted = ".".join(map(str, sub))
                raise ConfigError(f"{source} line {line}: key {dotted!r} is given twice (first on line "
                                  f"{seen[key_node.value]}); keep one.")
            seen[key_node.value] = line
            out[sub] = line
            _node_lines(value_node, sub, out, source)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _node_lines(item, path + (i,), out, source)
    return out


def check_yaml_shape(text: str, path: Path) -> None:
    """Refuse YAML that would take unbounded time or memory to load, before loading it: nesting deeper
    than MAX_YAML_DEPTH, aliases that expand to more than MAX_YAML_NODES values, an alias inside the
    node it names. Reads the event stream (PyYAML's parser is not recursive) and counts the values
    each anchored node expands to, so nothing is built."""
    sizes: dict[str, int] = {}
    stack: list[list] = []          # [values so far, anchor] of each open collection
    total = 0

    def fail(event, problem: str, fix: str):
        raise ConfigError(f"{path} line {event.start_mark.line + 1}: {problem}; {fix}.")

    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        size = None
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            if len(stack) >= MAX_YAML_DEPTH:
                fail(event, f"the YAML nests deeper than {MAX_YAML_DEPTH} levels", "a run config needs a few levels only")
            stack.append([1, event.anchor])
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            size, anchor = stack.pop()
            if anchor is not None:
                sizes[anchor] = size
        elif isinstance(event, yaml.ScalarEvent):
            size = 1
            if event.anchor is not None:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.AliasEvent):
            if any(anchor == event.anchor for _, anchor in stack):
                fail(event, f"alias *{event.anchor} refers to the node that contains it", "write the value out instead")
            size = sizes.get(event.anchor, 1)
        if size is not None:
            if stack:
                stack[-1][0] += size
            else:
                total += size
            if total + sum(c for c, _ in stack) > MAX_YAML_NODES:
                fail(event, f"the YAML expands to more than {MAX_YAML_NODES} values (aliases repeated inside "
                            "aliases?)", "write the values out or use fewer aliases")


def load_yaml(path: Path) -> tuple[dict, dict]:
    """Read a YAML config file. Returns (data, lines) with ``lines[key_path] = line number``.

    Only a regular file of at most MAX_CONFIG_BYTES is read, and its shape is checked
    (:func:`check_yaml_shape`) before it is loaded, so no file can make this hang."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found; check the path or run `devfab run` without a config for the default.") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the config file ({err.strerror}); make it a readable YAML file.") from None
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(f"{path}: not a regular file (a folder, device or pipe); give the path of a YAML config file.")
    if info.st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: {info.st_size:,} bytes is far too large for a run config (at most "
                          f"{MAX_CONFIG_BYTES:,}); give the YAML config file, not a data file.")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the config file ({err}); make it a readable UTF-8 YAML file.") from None
    if "\0" in text:
        raise ConfigError(f"{path}: the file contains NUL bytes, so it is not a YAML text file; give a YAML config.")
    try:
        check_yaml_shape(text, path)
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path}{where}: invalid YAML ({problem}); fix the syntax there.") from None
    if data is None:
        data, node = {}, None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the config must be a mapping of keys (input, name, stage sections), not a {type(data).__name__}.")
    return data, (_node_lines(node, source=str(path)) if node is not None else {})


def parse_override(text: str) -> tuple[tuple, Any]:
    """Parse ``stage.key=value`` (value in YAML syntax, list indices as integers) into (path, value)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected stage.key=value, e.g. --set coarsen.target_faces=2000.")
    dotted, raw = text.split("=", 1)
    if not dotted.strip():
        raise ConfigError(f"--set {text!r}: the key before '=' is empty; write stage.key=value.")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    path = tuple(int(p) if p.isdigit() else p for p in dotted.strip().split("."))
    return path, value


def apply_override(data: dict, path: tuple, value: Any, label: str | None = None) -> None:
    """Set ``data[path[0]][path[1]]... = value`` in place, creating intermediate mappings.
    ``label`` names the override in error messages (default ``--set KEY``)."""
    label = label or f"--set {'.'.join(map(str, path))}"
    target = data
    for i, part in enumerate(path[:-1]):
        nxt = path[i + 1]
        if not isinstance(target, (dict, list)):
            raise ConfigError(f"{label}: {'.'.join(map(str, path[:i]))} is a value ({target!r}), not a section; "
                              f"set it directly, e.g. --set {'.'.join(map(str, path[:i]))}=VALUE.")
        if isinstance(target, list):
            if not isinstance(part, int) or part >= len(target):
                raise ConfigError(f"{label}: index {part} is out of range.")
            target = target[part]
            continue
        if part not in target or target[part] is None:
            target[part] = [] if isinstance(nxt, int) else {}
        target = target[part]
    last = path[-1]
    if isinstance(target, list):
        if not isinstance(last, int) or last >= len(target):
            raise ConfigError(f"{label}: index {last} is out of range.")
        target[last] = value
    elif isinstance(target, dict):
        target[last] = value
    else:
        raise ConfigError(f"{label}: {'.'.join(map(str, path[:-1]))} is not a section.")


# --------------------------------------------------------------------------- validation


def _nearest(word: str, choices) -> str:
    match = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.5)
    return f"; did you mean {match[0]!r}?" if match else f"; valid keys: {', '.join(sorted(map(str, choices)))}."


def _model_fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """Valid field names of the (nested) model that contains location ``loc``."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        fields = getattr(current, "model_fields", {})
        if part not in fields:
            return []
        ann = fields[part].annotation
        current = _inner_model(ann)
        if current is None:
            return []
    return list(getattr(current, "model_fields", {}).keys())


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    """The BaseModel class inside an annotation such as ``Model | None`` or ``list[Model]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


def _where(source: str, lines: dict, path: tuple) -> str:
    for cut in range(len(path), -1, -1):
        if path[:cut] in lines:
            line = lines[path[:cut]]
            return line if isinstance(line, str) else f"{source} line {line}"
    return source


def validate_stage_section(stage: str, model: type[StageConfig], section: Any, source: str, lines: dict) -> StageConfig:
    """Validate one stage section; on error raise ConfigError naming key, file, line and a fix."""
    if section is None:
        section = {}
    if not isinstance(section, dict):
        raise ConfigError(f"{_where(source, lines, (stage,))}: section {stage!r} must be a mapping of settings, not {section!r}.")
    try:
        return model.model_validate(section)
    except ValidationError as err:
        first = err.errors()[0]
        loc = tuple(first["loc"])
        key = ".".join(str(p) for p in (stage,) + loc)
        where = _where(source, lines, (stage,) + loc)
        if first["type"] == "extra_forbidden":
            hint = _nearest(loc[-1], _model_fields_at(model, loc))
            raise ConfigError(f"{where}: unknown key {key!r}{hint}") from None
        if first["type"] == "missing":
            raise ConfigError(f"{where}: required key {key!r} is missing; add it to the {stage!r} section.") from None
        if first["type"] == "value_error":      # a stage's own check: its message says what to change
            text = str(first.get("ctx", {}).get("error", first["msg"]))
            raise ConfigError(f"{where}: {key}: {text.rstrip('.')}.") from None
        value = first.get("input")
        raise ConfigError(f"{where}: {key} = {value!r} is invalid: {first['msg'].rstrip('.')}; set a valid value.") from None


def check_run_name(name: Any, where: str) -> None:
    """A run name is a folder name under the output root: 1-64 letters, digits and ``._+=-``, starting
    with a letter or digit, and not a reserved folder of the root (``cache``)."""
    shown = repr(name) if len(repr(name)) <= 40 else repr(name)[:37] + "..."
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ConfigError(f"{where}: name = {shown} must be 1-64 letters, digits, '.', '_', '+', '=' or '-' "
                          "(a folder name), e.g. 'default'.")
    if name.lower() in RESERVED_NAMES:
        raise ConfigError(f"{where}: name = {name!r} is reserved (the output root keeps its cache there); "
                          "choose another name.")


def build_run_config(data: dict, lines: dict, source: str, stage_models: Mapping[str, type[StageConfig]],
                     base_dir: Path | None, input_override: str | None = None) -> RunConfig:
    """Validate raw config data against the registered stages and resolve the input path."""
    for key in data:
        if key not in RESERVED_KEYS and key not in stage_models:
            choices = list(RESERVED_KEYS) + list(stage_models)
            raise ConfigError(f"{_where(source, lines, (key,))}: unknown key {key!r}{_nearest(key, choices)}")
    name = data.get("name", "default")
    check_run_name(name, _where(source, lines, ("name",)))
    raw_input = input_override if input_override is not None else data.get("input")
    if raw_input is None:
        input_path = bundled_path("spot.obj")
    else:
        if not isinstance(raw_input, str) or not raw_input.strip():
            raise ConfigError(f"{_where(source, lines, ('input',))}: input = {raw_input!r} must be a path to a mesh file.")
        input_path = Path(raw_input).expanduser()
        if input_override is None and not input_path.is_absolute() and base_dir is not None:
            input_path = base_dir / input_path
        try:
            check_mesh_file(input_path)
        except MeshInputError as err:   # exit code 3 like any input-mesh problem, pointing at the key
            where = "--input" if input_override is not None else _where(source, lines, ("input",))
            raise MeshInputError(f"{where}: {err}") from None
    stages = {stage: validate_stage_section(stage, model, data.get(stage), source, lines)
              for stage, model in stage_models.items()}
    return RunConfig(input=input_path.resolve(), name=name, stages=stages, source=source)


def load_run_config(path: str | Path | None, stage_models: Mapping[str, type[StageConfig]],
                    overrides: list[str] = (), input_override: str | None = None,
                    settings: Sequence[tuple[str, Any, str]] = (), name: str | None = None) -> RunConfig:
    """Load a YAML run config (``None``: the bundled default), apply ``--set`` overrides, validate.

    ``settings`` are already-parsed overrides ``(dotted key, value, where)`` — a sweep's grid values —
    where ``where`` is what an error message points at; ``name`` replaces the run name."""
    if path is None:
        cfg_path = bundled_path("default.yaml")
        source = "default config"
        base_dir = None
    else:
        cfg_path = Path(path)
        source = str(cfg_path)
        base_dir = cfg_path.resolve().parent
    data, lines = load_yaml(cfg_path)
    for text in overrides:
        opath, value = parse_override(text)
        apply_override(data, opath, value)
        lines[opath] = f"--set {text}"  # errors in an override point at the override, not the file
    for dotted, value, where in settings:
        opath = tuple(int(p) if p.isdigit() else p for p in dotted.split("."))
        apply_override(data, opath, value, label=where)
        lines[opath] = where
    if name is not None:
        data["name"] = name
    return build_run_config(data, lines, source, stage_models, base_dir, input_override)
