"""The one YAML loader of msotool: safe types only, bounded in size, aliases and expanded nodes.

Every YAML the tool reads (settings, sidecars, map YAML, sweeps, rosbag2 metadata) goes through
:func:`load_file` or :func:`load_text`. A "billion laughs" document is a few hundred bytes whose aliases
expand to billions of nodes: the node graph is measured as if every alias were copied, and refused past
``MAX_NODES``, before anything is built or walked. Errors are one line (:class:`YamlError`).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml

MAX_BYTES = 1 << 20  # settings, sidecars and map YAML are a few kB
MAX_ALIASES = 100
MAX_NODES = 200_000  # nodes of the document with every alias expanded


class YamlError(ValueError):
    """A YAML document that is not loaded: the message is one line, without the file's name."""


def _expanded_nodes(root: yaml.Node) -> int:
    """Nodes of the document as if every alias were a copy (memoized; a cycle counts as too many)."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise YamlError("recursive alias")
        active.add(key)
        n = 1
        if isinstance(node, yaml.SequenceNode):
            n += sum(size(v) for v in node.value)
        elif isinstance(node, yaml.MappingNode):
            n += sum(size(k) + size(v) for k, v in node.value)
        active.discard(key)
        sizes[key] = min(n, MAX_NODES + 1)
        return sizes[key]

    return size(root)


class _Loader(yaml.SafeLoader):
    """SafeLoader that counts aliases as it composes."""

    aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                raise YamlError(f"more than {MAX_ALIASES} aliases")
        return super().compose_node(parent, index)


def _one_line(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc)
    return f"not valid YAML{where}: {' '.join(str(problem).split())}"


def load_text(text: str, max_bytes: int = MAX_BYTES) -> Any:
    """A YAML document from text (``None`` for an empty one)."""
    if len(text) > max_bytes:
        raise YamlError(f"larger than {max_bytes} bytes")
    try:
        loader = _Loader(text)  # it checks the characters already (a NUL is a ReaderError)
    except yaml.YAMLError as exc:
        raise YamlError(_one_line(exc)) from None
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_nodes(node) > MAX_NODES:
            raise YamlError(f"expands to more than {MAX_NODES} nodes (aliases)")
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise YamlError(_one_line(exc)) from None
    except RecursionError:
        raise YamlError("nested too deeply") from None
    finally:
        loader.dispose()


def read_text(path: str | Path, max_bytes: int = MAX_BYTES) -> str:
    """A small text file, refused if it is not a regular file, is larger than ``max_bytes`` or not UTF-8."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # before open(): opening a FIFO blocks
            raise YamlError("not a regular file (a device, FIFO or socket)")
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise YamlError(f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise YamlError(f"larger than {max_bytes} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise YamlError("not UTF-8 text") from None


def load_file(path: str | Path, max_bytes: int = MAX_BYTES) -> Any:
    """A YAML file, bounded (see the module's docstring)."""
    return load_text(read_text(path, max_bytes), max_bytes)
