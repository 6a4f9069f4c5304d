"""Reading YAML safely: one file at a time, every failure one line naming the file.

safe_load without anchors/aliases (no config needs them and they enable YAML bombs), without
duplicate keys (PyYAML keeps the last one silently) and with a size limit. Generic: it knows
no config section (rover_hil/config.py loads the folder).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from rover_hil.validate import ConfigError

MAX_FILE_BYTES = 1 << 20  # no legitimate config file comes near 1 MiB


class _NoAliasLoader(yaml.SafeLoader):
    """safe_load without anchors/aliases (no config needs them and they enable YAML bombs)
    and without duplicate keys (PyYAML keeps the last one silently: a value edited in one
    place while an older copy further down wins)."""

    def construct_document(self, node: Any) -> Any:
        _refuse_duplicates(node, "")
        return super().construct_document(node)

    def compose_node(self, parent: Any, index: Any) -> Any:  # noqa: D401
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases are not allowed", event.start_mark
            )
        return super().compose_node(parent, index)


class _NeedsFullCheck(Exception):
    """The fast loader saw an alias or a repeated key: _NoAliasLoader says which, where."""


# libyaml's parser, when PyYAML has it: the same values ~10x faster (a drive reads 8 files,
# ~25 ms in pure Python). It composes aliases as shared nodes and does not look for repeated
# keys, so the composed tree is checked for both first; any document it finds them in, or
# cannot parse, is read again by _NoAliasLoader, whose errors (and their lines) are the ones
# a user has always seen. Constructing the values is the same Python code in both.
_CLoader = getattr(yaml, "CSafeLoader", None)
if _CLoader is not None:

    class _FastLoader(_CLoader):  # type: ignore[misc, valid-type]
        def construct_document(self, node: Any) -> Any:
            _check_tree(node, set())
            return super().construct_document(node)

else:  # pragma: no cover - PyYAML built without libyaml
    _FastLoader = None


def _check_tree(node: Any, seen: set[int]) -> None:
    if id(node) in seen:  # a node reached twice: an alias
        raise _NeedsFullCheck
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        keys: set[Any] = set()
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                if key_node.value in keys:
                    raise _NeedsFullCheck
                keys.add(key_node.value)
            _check_tree(key_node, seen)
            _check_tree(value_node, seen)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            _check_tree(item, seen)


def _load(text: str) -> Any:
    if _FastLoader is not None:
        try:
            return yaml.load(text, Loader=_FastLoader)  # noqa: S506 - a CSafeLoader subclass
        except (yaml.YAMLError, _NeedsFullCheck):
            pass  # read again below: the pure-Python loader's verdict and message
    return yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass


def _refuse_duplicates(node: Any, path: str) -> None:
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            key = getattr(key_node, "value", None)
            if isinstance(key_node, yaml.ScalarNode):
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"{path}{key}: duplicate key (first on line {seen[key] + 1})",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark.line
            _refuse_duplicates(value_node, f"{path}{key}.")
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicates(item, f"{path.rstrip('.')}[{i}].")


def display_path(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def read_yaml(path: Path) -> Any:
    """Read one YAML file; every failure becomes a one-line ConfigError naming the file."""
    shown = display_path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise ConfigError(f"{shown}: file not found") from None
    except OSError as e:
        raise ConfigError(f"{shown}: cannot read ({e.strerror})") from None
    if size > MAX_FILE_BYTES:
        raise ConfigError(f"{shown}: file too large ({size} bytes, limit {MAX_FILE_BYTES})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{shown}: cannot read ({e})") from None
    try:
        return _load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(f"{shown}: invalid YAML: {problem}{where}") from None


def parse_value(text: str) -> Any:
    """One YAML scalar or flow value (a --set VALUE) with the same loader; yaml.YAMLError
    on bad YAML."""
    return _load(text)
