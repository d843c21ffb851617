"""The rulebook (data) and the token plan it gives for a backbone's LoRA shapes.

A rulebook (`rulebooks/<name>.json`) holds Algorithm 1 of the paper as data:
  groups      ordered; the first whose `contains` occurs in a module name decides its
              priority `[primary, secondary]`, where secondary "layer" means the layer index
  components  per group and module-name suffix: `up_chunks` (LoRA A, r x d_in) and
              `down_chunks` (LoRA B, d_out x r); null derives ceil(d / W)
Sorting key of a module: (primary, secondary or layer index, component rank) — the component
rank is its position in the rulebook (the paper's ComponentOffset), A before B.

A side of dimension d in n chunks holds L entries per chunk: L = min(d, W) when n is the
natural ceil(d / W) (so the last chunk is zero-padded, as the paper pads 1,152 to 1,536), else
L = ceil(d / n) (the action projections' 16 chunks of 64). The padded length is n * L; each
chunk fills the first L columns of an r x W grid.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

from wizard_core.errors import UserError

_LAYER = re.compile(r"\.layers\.(\d+)\.")
LORA_KEY = re.compile(r"^(?:base_model\.model\.)?(?P<module>.+?)\.lora_(?P<ab>[AB])(?:\.[^.]+)?\.weight$")


class TokenizeError(UserError, RuntimeError):
    """Raised for keys or tensors the plan cannot take; the message names the key."""


def module_of(key: str) -> tuple[str, str]:
    """PEFT key -> (module name, 'A' | 'B'); tolerates the adapter-name infix."""
    m = LORA_KEY.match(key)
    if not m:
        raise TokenizeError(f"Unexpected layer topology: {key!r} is not a LoRA A/B weight key")
    return m.group("module"), m.group("ab")


@dataclass(frozen=True)
class Side:
    """One LoRA matrix of a module laid out as token grids."""

    key: str  # module name + ".lora_A.weight" / ".lora_B.weight" (PEFT's saved name)
    ab: str  # "A" (up chunks in the paper's table) or "B" (down chunks)
    dim: int  # the non-rank dimension
    chunks: int
    chunk_len: int
    offset: int  # first token index

    @property
    def padded(self) -> int:
        return self.chunks * self.chunk_len


@dataclass(frozen=True)
class Component:
    group: str
    component: str
    up_chunks: int | None
    down_chunks: int | None
    rank: int  # position in the rulebook

    @property
    def pattern(self) -> str:
        return f"{self.group}...{self.component}" if self.component else self.group


class Rulebook:
    def __init__(self, data: dict, source: str = "<dict>"):
        try:
            self.name = data["name"]
            self.width = int(data["width"])
            self.groups = data["groups"]
            comps = data["components"]
        except (KeyError, TypeError, ValueError) as e:
            raise TokenizeError(f"rulebook {source}: malformed ({e})") from e
        self.source = source
        names = {g["name"] for g in self.groups}
        self.components = []
        for i, c in enumerate(comps):
            if c["group"] not in names:
                raise TokenizeError(f"rulebook {source}: component {c} names unknown group {c['group']!r}")
            self.components.append(Component(c["group"], c.get("component", ""), c.get("up_chunks"),
                                             c.get("down_chunks"), i))

    @classmethod
    def load(cls, name_or_path: str | Path) -> Rulebook:
        p = Path(name_or_path)
        if p.suffix == ".json" and p.is_file():
            return cls(json.loads(p.read_text()), str(p))
        res = resources.files("wizard_core.tokenize") / "rulebooks" / f"{name_or_path}.json"
        if not res.is_file():
            raise TokenizeError(f"no rulebook named {name_or_path!r} (and no such .json file)")
        return cls(json.loads(res.read_text()), f"rulebooks/{name_or_path}.json")

    def to_dict(self) -> dict:
        return {"name": self.name, "width": self.width, "groups": self.groups,
                "components": [{"group": c.group, "component": c.component, "up_chunks": c.up_chunks,
                                "down_chunks": c.down_chunks} for c in self.components]}

    def classify(self, module: str) -> tuple[tuple[int, int, int], Component]:
        """Algorithm 1: the sort key of a module name, or 'Unexpected layer topology'."""
        for g in self.groups:
            if g["contains"] in f".{module}":
                primary, secondary = g["priority"]
                if secondary == "layer":
                    m = _LAYER.search(f".{module}")
                    if not m:
                        raise TokenizeError(f"Unexpected layer topology: no layer index in {module!r}")
                    secondary = int(m.group(1))
                for c in self.components:
                    if c.group == g["name"] and (not c.component or module.endswith("." + c.component)):
                        return (int(primary), int(secondary), c.rank), c
                raise TokenizeError(
                    f"Unexpected layer topology: {module!r} is in group {g['name']!r} but matches "
                    f"none of its components in rulebook {self.source}"
                )
        raise TokenizeError(f"Unexpected layer topology: {module!r} (rulebook {self.source})")


def _side(dim: int, chunks: int | None, width: int, key: str) -> tuple[int, int]:
    natural = math.ceil(dim / width)
    if chunks is None:  # derived default
        chunks = natural
    # Full-width chunks (the last one zero-padded) when the count is the natural one, as the
    # paper's table pads 1,152 -> 1,536 and 257,152 -> 257,536; a larger explicit count
    # (the action projections' 16) spreads the dimension evenly.
    length = min(dim, width) if chunks == natural else math.ceil(dim / chunks)
    if length > width:
        raise TokenizeError(
            f"{key}: dimension {dim} does not fit {chunks} chunk(s) of width {width} "
            f"(the tensor's shape disagrees with the rulebook plan)"
        )
    if chunks * length - dim >= length:
        raise TokenizeError(f"{key}: {chunks} chunks for dimension {dim} leave an empty chunk")
    return chunks, length


@dataclass
class TokenPlan:
    """Where every LoRA tensor lives in the (T, r, W) token tensor."""

    rulebook: Rulebook
    rank: int
    sides: list[Side]
    shapes: dict[str, tuple[int, int]]  # module -> (d_out, d_in)
    components: dict[str, Component]  # module -> its rulebook component

    @property
    def width(self) -> int:
        return self.rulebook.width

    @property
    def total_tokens(self) -> int:
        return sum(s.chunks for s in self.sides)

    @cached_property
    def by_key(self) -> dict[str, Side]:
        return {s.key: s for s in self.sides}

    @classmethod
    def build(cls, rulebook: Rulebook, shapes: dict[str, tuple[int, int]], rank: int) -> TokenPlan:
        """`shapes`: Linear module name -> (out_features, in_features)."""
        if rank <= 0:
            raise TokenizeError(f"rank must be positive, got {rank}")
        keyed = []
        for module, shape in shapes.items():
            sort_key, comp = rulebook.classify(module)
            keyed.append((sort_key, module, tuple(int(x) for x in shape), comp))
        keyed.sort(key=lambda t: (t[0], t[1]))
        sides, offset, comps = [], 0, {}
        for _, module, (d_out, d_in), comp in keyed:
            comps[module] = comp
            for ab, dim, n in (("A", d_in, comp.up_chunks), ("B", d_out, comp.down_chunks)):
                key = f"{module}.lora_{ab}.weight"
                chunks, length = _side(dim, n, rulebook.width, key)
                sides.append(Side(key, ab, dim, chunks, length, offset))
                offset += chunks
        return cls(rulebook, rank, sides, {m: s for _, m, s, _ in keyed}, comps)

    def expected_shape(self, side: Side) -> tuple[int, int]:
        return (self.rank, side.dim) if side.ab == "A" else (side.dim, self.rank)

    def table(self) -> list[dict]:
        """One row per rulebook component, as the paper's table (counts, shapes, chunks, pads)."""
        rows: dict[int, dict] = {}
        for module, comp in self.components.items():
            a = self.by_key[f"{module}.lora_A.weight"]
            b = self.by_key[f"{module}.lora_B.weight"]
            shape = list(self.shapes[module])
            row = rows.get(comp.rank)
            if row is None:
                rows[comp.rank] = {
                    "pattern": comp.pattern, "count": 1, "shape": shape,
                    "up_chunks": a.chunks, "down_chunks": b.chunks,
                    "pad_up": a.padded if a.padded != a.dim else None,
                    "pad_down": b.padded if b.padded != b.dim else None,
                    "tokens": a.chunks + b.chunks,
                }
            else:
                if shape != row["shape"]:
                    raise TokenizeError(f"{module}: shape {shape} differs from {row['shape']} of {comp.pattern}")
                row["count"] += 1
                row["tokens"] += a.chunks + b.chunks
        return [rows[k] for k in sorted(rows)]

    def to_file(self) -> dict:
        """Everything needed to rebuild the plan exactly (rulebook, shapes, rank)."""
        return {"rulebook": self.rulebook.to_dict(), "rank": self.rank,
                "shapes": {m: list(s) for m, s in self.shapes.items()}, "total_tokens": self.total_tokens}

    @classmethod
    def from_file(cls, data: dict, source: str = "plan") -> TokenPlan:
        plan = cls.build(Rulebook(data["rulebook"], source), {m: tuple(s) for m, s in data["shapes"].items()},
                         int(data["rank"]))
        if plan.total_tokens != data.get("total_tokens", plan.total_tokens):
            raise TokenizeError(f"{source}: rebuilt plan has {plan.total_tokens} tokens, file says {data['total_tokens']}")
        return plan

    def to_json(self) -> dict:
        return {"rulebook": self.rulebook.name, "rank": self.rank, "width": self.width,
                "total_tokens": self.total_tokens, "components": self.table()}


def linear_shapes(model) -> dict[str, tuple[int, int]]:
    from torch import nn

    return {n: (m.out_features, m.in_features) for n, m in model.named_modules() if isinstance(m, nn.Linear)}
