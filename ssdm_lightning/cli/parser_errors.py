"""One line for a bad argument: the parser behind ``ssdm`` prints ``ssdm: error: ...`` and exits 2.

jsonargparse's own ``error`` prints the whole usage (about 90 lines) and a nested, indented report (a
value that fails a ``Union`` lists every member it tried). A user needs the key, what is wrong with it and,
for an option the class does not take, the ones it does.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from collections.abc import Iterator

from jsonargparse import ArgumentParser
from lightning.pytorch.cli import LightningArgumentParser


class ShortFormError(ValueError):
    """A command-line value that names nothing valid (a short form, a config file's fragment): one line."""


_KEY = re.compile(r'^Parser key "([^"]+)":\s*(.*)$', re.S)
_CLASS_PROBLEM = re.compile(r"Problem with given class_path '([^']+)':\s*\n\s*(.+)")
_NOT_ACCEPTED = re.compile(r"Option '([^']+)' is not accepted")
# a setting of an object given by name (--model.net mccnn_fst_skip --model.net.pool_radius 1)
_NESTED = re.compile(r"Given value: NestedArg\(key='([^']+)', val='([^']*)'\)")
_BY_NAME = re.compile(r"Expected a dot import path string: (\S+)")
# arguments that SSDMModule took until 0.1.0 and that belong to the strategy now (--model.strategy.margin)
_STRATEGY_KEYS = (
    "margin",
    "suppression_radius",
    "occlusion_length",
    "positive_offset",
    "negative_low",
    "negative_high",
)
_MOVED = re.compile(r"(?:--model\.|Group 'model' does not accept option ')(" + "|".join(_STRATEGY_KEYS) + r")\b")


def _moved_hint(message: str) -> str:
    """Where a strategy argument given to the model (an older config) belongs now, or ""."""
    match = _MOVED.search(message)
    if not match:
        return ""
    key = match.group(1)
    return (
        f"; {key} is an argument of the strategy now: --model.strategy.{key} (in a config: "
        f"model.strategy.init_args.{key}, with model.strategy.class_path, see configs/strategy/)"
    )


def _init_arguments(class_path: str) -> list[str]:
    """The arguments the parser accepts for ``class_path`` (empty where it cannot be imported).

    Resolved as jsonargparse resolves them, so a subclass's ``**kwargs`` passed on to its parent's
    ``__init__`` (``Kitti2015DataModule``) list the parent's arguments too.
    """
    module, _, name = class_path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
        parser = ArgumentParser(exit_on_error=False)
        parser.add_class_arguments(cls, "init_args", fail_untyped=False)
        return list(vars(parser.get_defaults()["init_args"]))
    except (ImportError, AttributeError, ValueError, TypeError):
        return []


def _top_level_items(text: str) -> list[str]:
    """``"list[str], <class 'NoneType'>"`` -> ``["list[str]", "<class 'NoneType'>"]``: commas outside brackets."""
    items, depth, start = [], 0, 0
    for k, char in enumerate(text):
        if char in "[(":
            depth += 1
        elif char in "])":
            depth -= 1
        if char == "," and depth == 0:
            items.append(text[start:k].strip())
            start = k + 1
    return [item for item in items + [text[start:].strip()] if item]


def _type_name(subtype: str) -> str:
    """``<class 'int'>`` -> ``int``, ``<class 'NoneType'>`` -> ``null``, ``list[str]`` as it is."""
    name = re.sub(r"<class '(?:[\w.]+\.)?(\w+)'>", r"\1", subtype)
    return "null" if name == "NoneType" else name


def _reason(lines: list[str]) -> str:
    """The first reason of a nested report; a failed ``Union`` as its member types and the value given (with
    why a container member refused it: ``--data.families [2001]`` has a number where ``list[str]`` wants text)."""
    if not lines:
        return "invalid value"
    if lines[0].startswith("Does not validate against any of the Union subtypes"):
        subtypes = next((line for line in lines if line.startswith("Subtypes: ")), "")
        given = next((line for line in lines if line.startswith("Given value: ")), "")
        inside = subtypes[len("Subtypes: ") :].strip()
        names = [_type_name(item) for item in _top_level_items(inside[1:-1] if inside[:1] in ("[", "(") else inside)]
        if names and given:
            text = f"expected {' or '.join(names)}, got {given[13:]!r}"
            if "float" in names and given[13:].strip().lower().lstrip("+-") in ("nan", "inf", "infinity"):
                text += " (a finite number)"
            # a container's refusal of an item (a plain int or str's refusal only repeats the above)
            if any("[" in name for name in names):
                items = [line[2:] for line in lines if line.startswith("- ") and "NoneType" not in line]
                if items:
                    text += f" ({items[0]}"
                    if re.search(r"Expected a <class 'str'>\. Got value: -?[\d.]+$", items[0]):
                        text += "; quote numbers meant as text: '[\"2001\"]'"
                    text += ")"
            return text
    return lines[0]


def condense_parser_error(message: str) -> str:
    """jsonargparse's error ``message`` as one line: ``--key: reason`` (valid options listed where known).

    >>> condense_parser_error('Parser key "trainer.max_steps":\\n  Expected a <class \\'int\\'>. Got value: abc')
    "--trainer.max_steps: Expected a <class 'int'>. Got value: abc"
    """
    match = _KEY.match(message.strip())
    if not match:
        return " ".join(line.strip() for line in message.splitlines() if line.strip()) + _moved_hint(message)
    key, rest = match.groups()
    nested, by_name = _NESTED.search(rest), _BY_NAME.search(rest)
    if nested and by_name:
        return _setting_of_a_name(key, by_name.group(1), *nested.groups())
    problem = _CLASS_PROBLEM.search(rest)
    if problem:
        class_path, reason = problem.group(1), problem.group(2).strip()
        option = _NOT_ACCEPTED.search(reason)
        if option:
            valid = _init_arguments(class_path)
            listed = f"; valid: {', '.join(valid)}" if valid else ""
            return f"--{key}.{option.group(1)}: not an argument of {class_path.rpartition('.')[2]}{listed}"
        nested = _KEY.match(reason)
        if nested:  # a value of one of the class's arguments: name that argument and the first reason given
            inner = [line.strip() for line in problem.string[problem.end(2) :].strip().splitlines()]
            return f"--{key}.{nested.group(1)}: {_reason(inner)}"
        return f"--{key} ({class_path.rpartition('.')[2]}): {reason}"
    return f"--{key}: {_reason([line.strip() for line in rest.splitlines() if line.strip()])}"


def _setting_of_a_name(key: str, name: str, setting: str, value: str) -> str:
    """``--model.net.pool_radius 1`` after a net given by its name: the name takes no settings, its class does."""
    import zoo  # the registry's classes, for the class path to give instead

    cls = zoo.MODELS.get(name)
    class_path = f"zoo.{cls.__name__}" if cls is not None else "CLASS_PATH"
    preset = f" --{key}.preset PRESET" if key == "model.net" else ""  # a class's preset is its own argument
    return (
        f"--{key}.{setting}: --{key} is the name {name!r}, which takes no settings; give its class first: "
        f"--{key} {class_path}{preset} --{key}.{setting} {value}"
    )


_GIVEN_CLASS = re.compile(r"Given value: Namespace\(class_path='([\w.]+)'")


def error_chain(error: BaseException | None) -> Iterator[BaseException]:
    """``error`` and the errors it was raised from or during (``__cause__``, else ``__context__``), once each."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        yield error
        seen.add(id(error))
        error = error.__cause__ or error.__context__


def class_init_error(error: BaseException | None) -> str | None:
    """A class's own refusal of a value (``MCCNNFst: pool_radius must be ...``) as one line, or None.

    jsonargparse builds an injected class (``--model.net zoo.MCCNNFst --model.net.skip_layer 9``) after the
    parse, and reports an error of its ``__init__`` only as one of the reasons of a failed ``Union``
    (``Expected a <class 'str'>`` being the other): that reason, with the class it belongs to.
    """
    for link in error_chain(error):
        message = str(link)
        given = _GIVEN_CLASS.search(message)
        if message.startswith("Does not validate against any of the Union subtypes") and given:
            reasons = [line.strip()[2:] for line in message.splitlines() if line.strip().startswith("- ")]
            reasons = [r for r in reasons if not r.startswith("Expected a ")]
            if reasons:
                return f"{given.group(1).rpartition('.')[2]}: {reasons[0]}"
    return None


class OneLineErrorParser(LightningArgumentParser):
    """LightningArgumentParser whose errors are one ``ssdm: error:`` line and exit status 2
    (``SSDM_DEBUG=1`` keeps jsonargparse's full report)."""

    def error(self, message: str, ex: Exception | None = None):
        # jsonargparse parses some values tentatively with exit_on_error off: those must still raise
        if not self.exit_on_error or os.environ.get("SSDM_DEBUG") or os.environ.get("JSONARGPARSE_DEBUG"):
            return super().error(message, ex)
        prog = self.prog.replace(" [options]", "")
        print(f"ssdm: error: {condense_parser_error(message)} (`{prog} --help` lists the options)", file=sys.stderr)
        raise SystemExit(2)
