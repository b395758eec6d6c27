"""A GenICam node map: feature names to device registers, from the camera's XML description.

The subset of GenApi that camera configuration needs: the register nodes IntReg,
MaskedIntReg (and StructReg entries), FloatReg, StringReg; the value nodes Integer, Float,
Boolean, Enumeration and Command; the formula nodes Converter, IntConverter, SwissKnife and
IntSwissKnife. Addresses may be built from several ``Address``/``pAddress`` terms and a
selector index (``pIndex`` with ``Offset``/``pOffset``). Availability and lock conditions
(``pIsAvailable``, ``pIsLocked``) are not evaluated; the device rejects what it refuses.
Values are always read from the device, never cached. Register access goes through a
``RegisterPort`` (GVCP here), so the map itself does no I/O of its own.
"""

from __future__ import annotations

import struct
import xml.etree.ElementTree as ET
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from typing import Literal, Protocol

from usm_autonomy.drivers.gige.genicam_formula import Formula, FormulaError

__all__ = ["GenICamError", "RegisterPort", "NodeMap", "Number"]

Number = int | float
Value = int | float | str | bool

_MAX_DEPTH = 64


class GenICamError(ValueError):
    """A feature is missing, has the wrong type, is out of range, or the XML is malformed."""


class RegisterPort(Protocol):
    """Byte access to the device's register space."""

    async def read(self, address: int, length: int) -> bytes: ...

    async def write(self, address: int, data: bytes) -> None: ...


@dataclass(slots=True)
class _Node:
    tag: str
    name: str
    el: ET.Element
    reg: ET.Element  # the element holding Address/Length/Endianess (StructReg for an entry)
    formulas: dict[str, Formula] = field(default_factory=dict)


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _parse_int(text: str | None, what: str) -> int:
    if text is None:
        raise GenICamError(f"{what}: missing integer")
    t = text.strip()
    try:
        return int(t, 16) if t.lower().startswith(("0x", "-0x")) else int(t)
    except ValueError:
        raise GenICamError(f"{what}: {text!r} is not an integer") from None


def _parse_float(text: str | None, what: str) -> float:
    if text is None:
        raise GenICamError(f"{what}: missing number")
    try:
        return float(text.strip())
    except ValueError:
        raise GenICamError(f"{what}: {text!r} is not a number") from None


class NodeMap:
    """Feature access by name over a ``RegisterPort``."""

    def __init__(self, nodes: dict[str, _Node], port: RegisterPort) -> None:
        self._nodes = nodes
        self._port = port
        self._locals: dict[str, Number] = {}

    @classmethod
    def from_xml(cls, xml: bytes | str, port: RegisterPort) -> NodeMap:
        try:
            root = ET.fromstring(xml)
        except ET.ParseError as exc:
            raise GenICamError(f"GenICam XML does not parse: {exc}") from exc
        if _local(root.tag) != "RegisterDescription":
            raise GenICamError(f"GenICam XML root is <{_local(root.tag)}>, not RegisterDescription")
        nodes: dict[str, _Node] = {}
        for el in _walk(root):
            tag = _local(el.tag)
            name = el.get("Name")
            if name is None:
                continue
            if tag == "StructEntry":
                continue  # added by their StructReg below
            nodes[name] = _Node(tag, name, el, el)
        for el in _walk(root):
            if _local(el.tag) != "StructReg":
                continue
            for entry in el:
                if _local(entry.tag) == "StructEntry" and entry.get("Name"):
                    name = entry.get("Name", "")
                    nodes[name] = _Node("StructEntry", name, entry, el)
        return cls(nodes, port)

    def with_port(self, port: RegisterPort) -> NodeMap:
        """The same description over another port (a new session): parsed once, reused."""
        return NodeMap(self._nodes, port)

    # -- introspection ---------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self._nodes

    def kind(self, name: str) -> str:
        return self._node(name).tag

    def features(self) -> list[str]:
        """Names of every value-carrying node (categories and ports excluded)."""
        return sorted(n for n, v in self._nodes.items() if v.tag not in ("Category", "Port"))

    def enum_entries(self, name: str) -> dict[str, int]:
        node = self._typed(name, {"Enumeration"})
        return {
            e.get("Name", ""): _parse_int(self._text(e, "Value"), f"{name}.{e.get('Name')}")
            for e in node.el
            if _local(e.tag) == "EnumEntry"
        }

    # -- public access ---------------------------------------------------------------------
    async def get(self, name: str) -> Value:
        """Read a feature: int, float, str (Enumeration entry or StringReg) or bool."""
        node = self._node(name)
        if node.tag == "Enumeration":
            raw = int(await self._number(node, 0))
            for entry, value in self.enum_entries(name).items():
                if value == raw:
                    return entry
            raise GenICamError(f"{name}: the device reports {raw}, which is no entry")
        if node.tag == "StringReg":
            addr = await self._address(node, 0)
            data = await self._port.read(addr, self._length(node))
            return data.split(b"\0", 1)[0].decode("latin-1")
        if node.tag == "Boolean":
            raw = int(await self._number(self._node(self._ref(node, "pValue")), 1))
            return raw == self._on_value(node)
        return await self._number(node, 0)

    async def set(self, name: str, value: Value) -> None:
        """Write a feature; Enumerations take an entry name (or its integer value)."""
        node = self._node(name)
        if node.tag == "Enumeration":
            entries = self.enum_entries(name)
            if isinstance(value, str):
                if value not in entries:
                    raise GenICamError(f"{name}: no entry {value!r} (have {sorted(entries)})")
                raw = entries[value]
            elif isinstance(value, int) and value in entries.values():
                raw = value
            else:
                raise GenICamError(f"{name}: {value!r} is none of {sorted(entries)}")
            await self._store(node, raw, 0)
            return
        if node.tag == "Boolean":
            target = self._node(self._ref(node, "pValue"))
            raw = self._on_value(node) if bool(value) else self._off_value(node)
            await self._store(target, raw, 1)
            return
        if node.tag == "StringReg":
            if not isinstance(value, str):
                raise GenICamError(f"{name} is a string feature, got {value!r}")
            self._check_writable(node)
            length = self._length(node)
            data = value.encode("latin-1")
            if len(data) >= length:
                raise GenICamError(f"{name}: {value!r} is longer than {length - 1} characters")
            await self._port.write(await self._address(node, 0), data.ljust(length, b"\0"))
            return
        if isinstance(value, (str, bool)) or not isinstance(value, (int, float)):
            raise GenICamError(f"{name} is a {node.tag}; it needs a number, got {value!r}")
        await self._store(node, value, 0)

    async def execute(self, name: str) -> None:
        """Run a Command feature."""
        node = self._typed(name, {"Command"})
        target = self._node(self._ref(node, "pValue"))
        if self._text(node.el, "CommandValue") is not None:
            raw: Number = _parse_int(self._text(node.el, "CommandValue"), f"{name}.CommandValue")
        else:
            raw = await self._number(self._node(self._ref(node, "pCommandValue")), 1)
        await self._store(target, int(raw), 1)

    # -- helpers ---------------------------------------------------------------------------
    def _node(self, name: str) -> _Node:
        try:
            return self._nodes[name]
        except KeyError:
            raise GenICamError(f"the camera has no feature {name!r}") from None

    def _typed(self, name: str, tags: Collection[str]) -> _Node:
        node = self._node(name)
        if node.tag not in tags:
            raise GenICamError(f"{name} is a {node.tag}, expected one of {sorted(tags)}")
        return node

    @staticmethod
    def _text(el: ET.Element, child: str) -> str | None:
        for c in el:
            if _local(c.tag) == child:
                return (c.text or "").strip()
        return None

    def _ref(self, node: _Node, child: str) -> str:
        ref = self._text(node.el, child)
        if not ref:
            raise GenICamError(f"{node.name} ({node.tag}) has no <{child}>")
        return ref

    def _length(self, node: _Node) -> int:
        text = self._text(node.reg, "Length")
        return 4 if text is None else _parse_int(text, f"{node.name}.Length")

    def _on_value(self, node: _Node) -> int:
        t = self._text(node.el, "OnValue")
        return 1 if t is None else _parse_int(t, f"{node.name}.OnValue")

    def _off_value(self, node: _Node) -> int:
        t = self._text(node.el, "OffValue")
        return 0 if t is None else _parse_int(t, f"{node.name}.OffValue")

    def _check_writable(self, node: _Node) -> None:
        if (self._text(node.reg, "AccessMode") or "RW") == "RO":
            raise GenICamError(f"{node.name} is read-only")

    def _width(self, node: _Node) -> int:
        text = self._text(node.reg, "Length")
        width = 4 if text is None else _parse_int(text, f"{node.name}.Length")
        if not 1 <= width <= 8 and node.tag != "StringReg":
            raise GenICamError(f"{node.name}: register length {width} is not 1..8 bytes")
        return width

    async def _address(self, node: _Node, depth: int) -> int:
        el = node.reg
        total = 0
        found = False
        for c in el:
            tag = _local(c.tag)
            if tag == "Address":
                total += _parse_int(c.text, f"{node.name}.Address")
                found = True
            elif tag == "pAddress":
                total += int(await self._number(self._node((c.text or "").strip()), depth + 1))
                found = True
            elif tag == "pIndex":
                index = int(await self._number(self._node((c.text or "").strip()), depth + 1))
                if c.get("Offset") is not None:
                    offset = _parse_int(c.get("Offset"), f"{node.name}.pIndex@Offset")
                elif c.get("pOffset") is not None:
                    ref = self._node(c.get("pOffset", ""))
                    offset = int(await self._number(ref, depth + 1))
                else:
                    offset = self._length(node)
                total += index * offset
        if not found:
            raise GenICamError(f"{node.name} ({node.tag}) has no address")
        return total

    def _endian(self, el: ET.Element) -> Literal["little", "big"]:
        return "big" if (self._text(el, "Endianess") or "LittleEndian") == "BigEndian" else "little"

    def _field(self, node: _Node, width: int) -> tuple[int, int]:
        """(shift, bit count) of a MaskedIntReg/StructEntry inside its register."""
        el = node.el
        reg_bits = 8 * width
        big = self._endian(node.reg) == "big"
        if self._text(el, "Bit") is not None:
            lsb = msb = _parse_int(self._text(el, "Bit"), f"{node.name}.Bit")
        else:
            lsb = _parse_int(self._text(el, "LSB"), f"{node.name}.LSB")
            msb = _parse_int(self._text(el, "MSB"), f"{node.name}.MSB")
        if big:  # bit 0 is the most significant bit of a big-endian register
            shift, bits = reg_bits - 1 - lsb, lsb - msb + 1
        else:
            shift, bits = lsb, msb - lsb + 1
        if bits <= 0 or shift < 0 or shift + bits > reg_bits:
            raise GenICamError(f"{node.name}: bit field LSB={lsb} MSB={msb} does not fit")
        return shift, bits

    async def _number(self, node: _Node, depth: int) -> Number:
        if depth > _MAX_DEPTH:
            raise GenICamError(f"{node.name}: node references nest too deep (a cycle?)")
        tag = node.tag
        if tag in ("IntReg", "MaskedIntReg", "StructEntry"):
            width = self._width(node)
            data = await self._port.read(await self._address(node, depth), width)
            signed_field = (self._text(node.el, "Sign") or "Unsigned") == "Signed"
            if tag == "IntReg":
                return int.from_bytes(data, self._endian(node.reg), signed=signed_field)
            raw = int.from_bytes(data, self._endian(node.reg), signed=False)
            shift, bits = self._field(node, width)
            bitfield = (raw >> shift) & ((1 << bits) - 1)
            if signed_field and bitfield >> (bits - 1):
                bitfield -= 1 << bits
            return bitfield
        if tag == "FloatReg":
            width = self._length(node)
            if width not in (4, 8):
                raise GenICamError(f"{node.name}: FloatReg length {width} is neither 4 nor 8")
            data = await self._port.read(await self._address(node, depth), width)
            fmt = (">" if self._endian(node.el) == "big" else "<") + ("f" if width == 4 else "d")
            return float(struct.unpack(fmt, data)[0])
        if tag in ("Integer", "Float", "Enumeration"):
            v: Number
            if self._text(node.el, "pValue") is not None:
                v = await self._number(self._node(self._ref(node, "pValue")), depth + 1)
            elif node.name in self._locals:
                v = self._locals[node.name]
            else:
                text = self._text(node.el, "Value")
                if text is None:
                    raise GenICamError(f"{node.name} has neither <pValue> nor <Value>")
                v = _parse_float(text, node.name) if tag == "Float" else _parse_int(text, node.name)
            return float(v) if tag == "Float" else int(v)
        if tag == "Boolean":
            raw = int(await self._number(self._node(self._ref(node, "pValue")), depth + 1))
            return int(raw == self._on_value(node))
        if tag in ("Converter", "IntConverter"):
            env = await self._variables(node, depth)
            env["TO"] = await self._number(self._node(self._ref(node, "pValue")), depth + 1)
            return self._formula(node, "FormulaFrom", tag == "IntConverter").evaluate(env)
        if tag in ("SwissKnife", "IntSwissKnife"):
            env = await self._variables(node, depth)
            integer = tag == "IntSwissKnife"
            for c in node.el:
                if _local(c.tag) == "Constant" and c.get("Name"):
                    env[c.get("Name", "")] = _parse_float(c.text, f"{node.name}.Constant")
                elif _local(c.tag) == "Expression" and c.get("Name"):
                    key = f"Expression:{c.get('Name')}"
                    if key not in node.formulas:
                        node.formulas[key] = self._compile(c.text or "", integer, env, node)
                    env[c.get("Name", "")] = node.formulas[key].evaluate(env)
            return self._formula(node, "Formula", integer, env).evaluate(env)
        raise GenICamError(f"{node.name} is a {tag}, which has no numeric value")

    async def _variables(self, node: _Node, depth: int) -> dict[str, Number]:
        env: dict[str, Number] = {}
        for c in node.el:
            if _local(c.tag) == "pVariable" and c.get("Name"):
                ref = self._node((c.text or "").strip())
                env[c.get("Name", "")] = await self._number(ref, depth + 1)
        return env

    def _compile(self, text: str, integer: bool, env: dict[str, Number], node: _Node) -> Formula:
        try:
            return Formula.parse(text, integer=integer, declared=frozenset(env) | {"TO", "FROM"})
        except FormulaError as exc:
            raise GenICamError(f"{node.name}: {exc}") from exc

    def _formula(
        self, node: _Node, child: str, integer: bool, env: dict[str, Number] | None = None
    ) -> Formula:
        f = node.formulas.get(child)
        if f is None:
            text = self._text(node.el, child)
            if text is None:
                raise GenICamError(f"{node.name} ({node.tag}) has no <{child}>")
            f = self._compile(text, integer, env or {}, node)
            node.formulas[child] = f
        return f

    async def _check_range(self, node: _Node, value: Number, depth: int) -> None:
        lo = hi = None
        for key in ("Min", "pMin"):
            t = self._text(node.el, key)
            if t is not None:
                lo = (
                    _parse_float(t, node.name)
                    if key == "Min"
                    else await self._number(self._node(t), depth + 1)
                )
        for key in ("Max", "pMax"):
            t = self._text(node.el, key)
            if t is not None:
                hi = (
                    _parse_float(t, node.name)
                    if key == "Max"
                    else await self._number(self._node(t), depth + 1)
                )
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise GenICamError(f"{node.name}: {value} is outside [{lo}, {hi}]")
        inc = self._text(node.el, "Inc")
        if inc is not None and node.tag == "Integer":
            step = _parse_int(inc, f"{node.name}.Inc")
            base = int(lo) if lo is not None else 0
            if step > 1 and (int(value) - base) % step:
                raise GenICamError(f"{node.name}: {value} is not {base} + k * {step}")

    async def _store(self, node: _Node, value: Number, depth: int) -> None:
        if depth > _MAX_DEPTH:
            raise GenICamError(f"{node.name}: node references nest too deep (a cycle?)")
        tag = node.tag
        if tag in ("Integer", "Float", "Enumeration"):
            if tag != "Enumeration":
                await self._check_range(node, value, depth)
            if self._text(node.el, "pValue") is not None:
                await self._store(self._node(self._ref(node, "pValue")), value, depth + 1)
            elif self._text(node.el, "Value") is not None:
                self._locals[node.name] = float(value) if tag == "Float" else int(value)
            else:
                raise GenICamError(f"{node.name} has neither <pValue> nor <Value>")
            return
        if tag in ("Converter", "IntConverter"):
            env = await self._variables(node, depth)
            env["FROM"] = value
            raw = self._formula(node, "FormulaTo", tag == "IntConverter").evaluate(env)
            await self._store(self._node(self._ref(node, "pValue")), raw, depth + 1)
            return
        if tag in ("IntReg", "MaskedIntReg", "StructEntry"):
            self._check_writable(node)
            width = self._width(node)
            addr = await self._address(node, depth)
            iv = int(round(value))
            endian = self._endian(node.reg)
            if tag == "IntReg":
                lim = 1 << (8 * width)
                if not -(lim >> 1) <= iv < lim:
                    raise GenICamError(f"{node.name}: {iv} does not fit {width} bytes")
                await self._port.write(addr, (iv % lim).to_bytes(width, endian))
                return
            shift, bits = self._field(node, width)
            if not -(1 << (bits - 1)) <= iv < (1 << bits):
                raise GenICamError(f"{node.name}: {iv} does not fit a {bits}-bit field")
            raw = int.from_bytes(await self._port.read(addr, width), endian)
            mask = ((1 << bits) - 1) << shift
            raw = (raw & ~mask) | ((iv << shift) & mask)
            await self._port.write(addr, raw.to_bytes(width, endian))
            return
        if tag == "FloatReg":
            self._check_writable(node)
            width = self._length(node)
            fmt = (">" if self._endian(node.el) == "big" else "<") + ("f" if width == 4 else "d")
            await self._port.write(await self._address(node, depth), struct.pack(fmt, value))
            return
        raise GenICamError(f"{node.name} is a {tag}, which cannot be written")


def _walk(el: ET.Element) -> Iterator[ET.Element]:
    """Top-level nodes, descending into <Group> elements."""
    for c in el:
        if _local(c.tag) == "Group":
            yield from _walk(c)
        else:
            yield c
