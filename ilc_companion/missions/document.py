"""The YAML reader of mission files: plain data only (no tags, no code), with the line of every
key, so that each problem is reported as `file:line: key.path: what is wrong (what to write)`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..errors import BadInput
from ..settings import Setting, SettingError, describe
from .schema import FIELD


class MissionError(BadInput):
    """A mission that cannot be flown, with the file, line and key path of the problem."""


class Document:
    """A YAML document as plain data plus the line of every key path, for error messages."""

    MAX_NODES = 100_000  # a mission is a few hundred nodes; aliases must not expand beyond this

    def __init__(self, text: str, source: Path):
        self.source = source
        self.lines: dict[tuple, int] = {}
        self._nodes = 0
        self._open: set[int] = set()  # collection nodes being built: an alias to one of them is a cycle
        self.overridden: dict[tuple, str] = {}  # key paths set by `override`, and what set them
        loader = None
        try:
            loader = yaml.SafeLoader(text)  # the reader checks the characters here already
            node = loader.get_single_node()
            self.data = self._build(node, (), loader) if node is not None else None
        except yaml.MarkedYAMLError as problem:
            mark = problem.problem_mark or problem.context_mark
            line = mark.line + 1 if mark else 1
            context = ""
            if problem.context and problem.context_mark and problem.context_mark is not mark:
                context = f" ({problem.context} at line {problem.context_mark.line + 1})"
            raise MissionError(f"{source}:{line}: not valid YAML: {problem.problem}{context}") from None
        except yaml.reader.ReaderError as problem:
            line = text.count("\n", 0, max(problem.position, 0)) + 1 if isinstance(text, str) else 1
            char = f"U+{problem.character:04X}" if isinstance(problem.character, int) else repr(problem.character)
            raise MissionError(f"{source}:{line}: not valid YAML: character {char} is not allowed "
                               f"({problem.reason})") from None
        except yaml.YAMLError as problem:
            raise MissionError(f"{source}:1: not valid YAML: {problem}") from None
        except RecursionError:
            raise MissionError(f"{source}:1: not valid YAML: nested too deeply") from None
        finally:
            if loader is not None:
                loader.dispose()

    def _where(self, path: tuple) -> str:
        # a key with a line break or control character would break the one-line message: quote it
        return ".".join(str(p) if str(p).isprintable() else repr(p) for p in path) or "(top level)"

    def _build(self, node, path, loader):
        self.lines.setdefault(path, node.start_mark.line + 1)
        self._nodes += 1
        if self._nodes > self.MAX_NODES:
            raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: "
                               f"more than {self.MAX_NODES} values (aliases expanding?): write the mission out")
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
            plain = "tag:yaml.org,2002:map" if isinstance(node, yaml.MappingNode) else "tag:yaml.org,2002:seq"
            if node.tag != plain:
                raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: the tag "
                                   f"{node.tag} is not allowed (missions are plain data: remove the tag)")
            if id(node) in self._open:
                raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: "
                                   f"an alias refers to a value that contains it (write the value out)")
            self._open.add(id(node))
            try:
                return self._build_collection(node, path, loader)
            finally:
                self._open.discard(id(node))
        return self._scalar(node, path, loader)

    def _scalar(self, node, path, loader):
        """A scalar's value: text its type cannot read (2001-13-45, !!int foo) is the mission's error."""
        line = node.start_mark.line + 1
        text = node.value
        shown = repr(text) if len(text) <= 40 else f"{text[:40]!r}... ({len(text)} characters)"
        try:
            value = loader.construct_object(node)
        except (ValueError, TypeError, AttributeError, KeyError, OverflowError):  # PyYAML's own, unwrapped
            raise MissionError(f"{self.source}:{line}: {self._where(path)}: {shown} is not a valid "
                               f"{node.tag.rsplit(':', 1)[-1]} (quote it if it is text)") from None
        if isinstance(value, int) and value.bit_length() > 1024:  # beyond any float; str() of it may fail
            raise MissionError(f"{self.source}:{line}: {self._where(path)}: expected a finite number, "
                               f"got a too large integer {shown}")
        if node.style is None and isinstance(value, (int, float)) and not isinstance(value, bool):
            digits = text.replace("_", "").lstrip("+-")
            if ":" in digits or (len(digits) > 1 and digits[0] == "0" and digits[1].isdigit()):
                # YAML 1.1 (PyYAML) reads 1:30 as 90 (base 60) and 010 as 8 (octal): never what a mission means
                meant = "" if ":" in digits else f" or {text.replace('0', '', 1)}"
                raise MissionError(f"{self.source}:{line}: {self._where(path)}: {shown} reads as {value} in YAML 1.1 "
                                   f"({'base 60' if ':' in digits else 'octal'}): write the number as you mean it "
                                   f"({value}{meant}), or quote it if it is text")
        return value

    def _build_collection(self, node, path, loader):
        if isinstance(node, yaml.MappingNode):
            out = {}
            for key_node, value_node in node.value:
                line = key_node.start_mark.line + 1
                if not isinstance(key_node, yaml.ScalarNode):
                    raise MissionError(f"{self.source}:{line}: {self._where(path)}: keys must be names, "
                                       f"not a {'list' if isinstance(key_node, yaml.SequenceNode) else 'mapping'}")
                key = self._scalar(key_node, path, loader)
                if not isinstance(key, str):
                    raise MissionError(f"{self.source}:{line}: {self._where(path)}: keys must be names, "
                                       f"not {key!r}")
                if key in out:
                    raise MissionError(f"{self.source}:{line}: {self._where(path + (key,))}: given twice")
                self.lines[path + (key,)] = line  # errors about a key point at the key, not at its value
                out[key] = self._build(value_node, path + (key,), loader)
            return out
        return [self._build(item, path + (i,), loader) for i, item in enumerate(node.value)]

    def error(self, path: tuple, message: str) -> MissionError:
        for length in range(len(path), 0, -1):  # a key given on the command line: the message names it
            if path[:length] in self.overridden:
                return MissionError(f"{self.overridden[path[:length]]}: {self._where(path)}: {message}")
        probe = path
        while probe and probe not in self.lines:
            probe = probe[:-1]
        line = self.lines.get(probe, 1)
        return MissionError(f"{self.source}:{line}: {self._where(path)}: {message}")

    def override(self, path: tuple, value: Any, label: str) -> None:
        """Set the key at `path` (sections made as needed) as `label` (--set KEY=VALUE, a sweep's
        axis) gives it; it is then checked like the file's own keys, and errors about it name `label`."""
        if not isinstance(self.data, dict):
            raise MissionError(f"{label}: {self.source} is not a mapping of keys")
        mapping = self.data
        for depth, key in enumerate(path[:-1]):
            inner = mapping.setdefault(key, {})
            if inner is None:
                inner = mapping[key] = {}
            if not isinstance(inner, dict):
                raise MissionError(f"{label}: {self._where(path[:depth + 1])} is not a section of keys in "
                                   f"{self.source}, so it holds no {path[depth + 1]}")
            mapping = inner
        mapping[path[-1]] = value
        self.overridden[path] = label


class Section:
    """Reads one mapping of the document, checking types and ranges, then that nothing is left over."""

    def __init__(self, doc: Document, value: Any, path: tuple):
        self.doc, self.path = doc, path
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise doc.error(path, f"expected a mapping of keys, got {describe(value)}")
        self.value = value
        self.used: set[str] = set()

    def section(self, key: str) -> "Section":
        """The mapping under `key`, required unless its Field has a default."""
        if FIELD[self._key(key)].default is None and key not in self.value:
            raise self.doc.error(self.path + (key,), "missing (this section is required)")
        self.used.add(key)
        return Section(self.doc, self.value.get(key), self.path + (key,))

    def read(self, key: str, default: Any = None) -> Any:
        """The value of `key`, checked against its declaration; `default` for one the reader works out."""
        return self.read_setting(FIELD[self._key(key)], key, default)

    def read_setting(self, setting: Setting, key: str | None = None, default: Any = None) -> Any:
        """The value of `key` (the setting's name by default) checked against `setting`."""
        key = setting.name if key is None else key
        default = setting.default if default is None else default
        path = self.path + (key,)
        self.used.add(key)
        if key not in self.value or self.value[key] is None:
            if default is None:
                raise self.doc.error(path, f"missing (expected {setting.expected()})")
            return default
        try:
            return setting.check(self.value[key])
        except SettingError as problem:
            raise self.doc.error(path + problem.inside, str(problem)) from None

    def _key(self, key: str) -> str:
        return ".".join(str(p) for p in self.path + (key,))

    def finish(self) -> None:
        unknown = sorted(set(self.value) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise self.doc.error(self.path + (unknown[0],), f"unknown key (known here: {known})")
