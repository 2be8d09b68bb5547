"""Reading a config file: bytes, text and YAML.

At most MAX_BYTES, strict UTF-8, the YAML safe loader only, with depth, size and duplicate-key
checks of the tree.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .base import ConfigError, MAX_BYTES, MAX_DEPTH, MAX_NODES, _join


def _check_nodes(root: yaml.Node, source: str) -> None:
    """Depth, size and duplicate-key checks on the composed YAML tree."""
    count = 0
    stack = [(root, 0, ())]
    while stack:
        node, depth, loc = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise ConfigError("", f"{source}: too many YAML nodes (more than {MAX_NODES}, aliases expanded)")
        if depth > MAX_DEPTH:
            raise ConfigError(_join(loc), f"{_join(loc) or source}: nesting deeper than {MAX_DEPTH} levels")
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for key, val in node.value:
                k = key.value if isinstance(key, yaml.ScalarNode) else "<complex key>"
                if not isinstance(key, yaml.ScalarNode):
                    raise ConfigError(_join(loc), f"{_join(loc) or source}: line {key.start_mark.line + 1}: "
                                                  "mapping keys must be plain names")
                if k in seen:
                    p = _join(loc + (k,))
                    raise ConfigError(p, f"{p}: duplicate key at line {key.start_mark.line + 1} "
                                         f"(first given at line {seen[k]})")
                seen[k] = key.start_mark.line + 1
                stack.append((val, depth + 1, loc + (k,)))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                stack.append((item, depth + 1, loc + (i,)))


def read_yaml(text: str, source: str = "config") -> Any:
    """Parse YAML text with the safe loader only, after the tree checks."""
    try:
        loader = yaml.SafeLoader(text)
    except yaml.YAMLError as e:  # the reader rejects control characters up front
        raise ConfigError("", f"{source}: YAML error: {' '.join(str(e).split())}") from None
    try:
        node = loader.get_single_node()
        if node is None:
            raise ConfigError("", f"{source}: the file is empty, expected a mapping of sections")
        _check_nodes(node, source)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = (e.problem or e.context or "invalid YAML").strip()
        raise ConfigError("", f"{source}: YAML syntax error{where}: {what}") from None
    except yaml.YAMLError as e:
        raise ConfigError("", f"{source}: YAML error: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise ConfigError("", f"{source}: nesting deeper than {MAX_DEPTH} levels") from None
    finally:
        loader.dispose()


def decode_config(raw: bytes, source: str = "config") -> str:
    """Config bytes -> text: at most :data:`MAX_BYTES`, strict UTF-8 (as ``run``, ``check`` and ``sweep`` read)."""
    if len(raw) > MAX_BYTES:
        size = f"more than {MAX_BYTES / 1e6:g} MB" if len(raw) == MAX_BYTES + 1 else f"{len(raw) / 1e6:.1f} MB"
        raise ConfigError("", f"{source}: file is {size}, expected at most {MAX_BYTES / 1e6:g} MB")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError("", f"{source}: not UTF-8 text (byte {e.start})") from None


def read_config_bytes(path: str | Path) -> bytes:
    """The bytes of a config file, reading at most :data:`MAX_BYTES` + 1 (an endless ``/dev/zero`` stops there).

    Raises
    ------
    ConfigError
        The file is larger than :data:`MAX_BYTES`, a folder, or unreadable.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise ConfigError("", f"{p}: file is {size / 1e6:.1f} MB, expected at most {MAX_BYTES / 1e6:g} MB")
        with p.open("rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except ConfigError:
        raise
    except IsADirectoryError:
        raise ConfigError("", f"{p}: is a directory, expected a YAML file") from None
    except OSError as e:
        raise ConfigError("", f"{p}: cannot read the file ({e.strerror or e})") from None
    if len(raw) > MAX_BYTES:
        raise ConfigError("", f"{p}: file is more than {MAX_BYTES / 1e6:g} MB, expected at most "
                              f"{MAX_BYTES / 1e6:g} MB")
    return raw
