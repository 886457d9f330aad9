"""Sites by name: the output of any Flax Linen module's method, read or rewritten from outside.

A site is written `MODULE_PATH:METHOD[START:STOP]`: the module's path from the root module,
'/'-joined ('' for the root itself), the method whose return value is the latent, and an
optional slice of its last axis (the part the history buffer holds and the edit rewrites; the
trigger reads the whole output). Examples, on the shipped attention policy and on the plain MLP
of `lae_jax.mlp_policy`:

    trunk:encode[10:30]     Z1's neighbour-and-obstacle part (the preset `z1_partial`)
    trunk:mix               Z2 (the preset `z2_all`)
    hidden_1:__call__       the MLP's second hidden layer (its Dense output, before the tanh)

The three presets of `lae_jax.editor.SITES` are names for sites of the shipped policy
(`PRESETS`). Everything here runs at trace time through `flax.linen.intercept_methods`: the
interceptor sees every method call of every module (`context.module.path`,
`context.method_name`), lets the call run, and hands the output of the named one to a reader
or a rewriter; so it jits, scans and vmaps like the network itself, and costs nothing at run
time. The network needs no split points: any `nn.Module` whose `__call__` maps observations
(..., obs_dim) to actions works, provided the site's output is shaped (..., width) with the
observation's leading axes (one latent per drone).

    y, reads = run(net, params, obs, reads={"z": site})              # read (collection)
    y, z, _, _ = edit(net, params, obs, site, fn)                    # rewrite (Algorithm 1)
    site, width = check(net, params, obs_dim, site)                  # SiteError if absent
    listing = available(net, params, obs_dim)                        # every site and shape
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp

_SITE = re.compile(r"^(?P<module>[A-Za-z0-9_/]*):(?P<method>[A-Za-z_]\w*)"
                   r"(?:\[(?P<start>\d*):(?P<stop>\d*)\])?$")


class SiteError(ValueError):
    """A site that does not parse, does not exist on a network, or has another shape; the
    message is one line naming it."""


@dataclasses.dataclass(frozen=True)
class Site:
    """A named site: module path, method, and the slice of its output's last axis."""

    module: str  # '/'-joined path from the root module ('' = the root)
    method: str  # the method whose return value is the latent
    start: int = 0
    stop: int | None = None  # None: to the end (resolved against a network by `resolve`)

    def __post_init__(self) -> None:
        if self.start < 0 or (self.stop is not None and self.stop <= self.start):
            raise SiteError(f"site {self}: the slice [{self.start}:{self.stop}] is empty or "
                            "negative")

    @classmethod
    def parse(cls, text: str) -> Site:
        """`MODULE_PATH:METHOD[START:STOP]` -> Site."""
        m = _SITE.match(str(text).strip())
        if not m:
            raise SiteError(f"site {text!r}: expected MODULE_PATH:METHOD[START:STOP] (e.g. "
                            "trunk:encode[10:30] or hidden_1:__call__) or one of the presets "
                            f"{tuple(PRESETS)}")
        start, stop = m.group("start"), m.group("stop")
        return cls(m.group("module").strip("/"), m.group("method"), int(start or 0),
                   int(stop) if stop else None)

    def __str__(self) -> str:
        sl = "" if (self.start, self.stop) == (0, None) else f"[{self.start}:{self.stop or ''}]"
        return f"{self.module}:{self.method}{sl}"

    @property
    def path(self) -> tuple[str, ...]:
        """The module path as Flax writes it (`nn.Module.path`)."""
        return tuple(p for p in self.module.split("/") if p)

    @property
    def call(self) -> str:
        """The method call alone, `MODULE_PATH:METHOD` (what a dataset records)."""
        return f"{self.module}:{self.method}"

    def matches(self, path: tuple[str, ...], method: str) -> bool:
        return path == self.path and method == self.method

    @property
    def resolved(self) -> bool:
        return self.stop is not None

    @property
    def slice(self) -> slice:
        if self.stop is None:
            raise SiteError(f"site {self}: its width is unknown until it is resolved against "
                            "a network (lae_jax.sites.resolve)")
        return slice(self.start, self.stop)

    @property
    def dim(self) -> int:
        s = self.slice
        return s.stop - s.start

    def with_width(self, width: int) -> Site:
        """This site with its open slice closed at the output's width; SiteError if the slice
        does not fit it."""
        stop = width if self.stop is None else self.stop
        if stop > width:
            raise SiteError(f"site {self}: the slice ends at {stop} but the output has "
                            f"{width} values")
        return dataclasses.replace(self, stop=stop)


# The presets of `lae_jax.editor.SITES`: sites of the shipped attention policy (Z1 = 30 values
# out of the trunk's `encode`, Z2 = 30 out of its `mix`).
PRESETS = {"z1_all": Site("trunk", "encode", 0, 30),
           "z1_partial": Site("trunk", "encode", 10, 30),
           "z2_all": Site("trunk", "mix", 0, 30)}


def site_of(name: str | Site) -> Site:
    """A preset's site, or the parse of a site by name."""
    if isinstance(name, Site):
        return name
    return PRESETS[name] if name in PRESETS else Site.parse(name)


def _module_name(net: nn.Module) -> str:
    return type(net).__name__


def run(net: nn.Module, params, obs: jax.Array, *, reads: Mapping[str, Site] | None = None,
        replace: tuple[Site, jax.Array] | None = None):
    """`net.apply({'params': params}, obs)`, capturing the outputs of `reads` (name -> Site)
    and, with `replace` (site, value), giving `value` as that site's output instead of running
    its method. Returns (net output, {name: latent}). A site the forward never calls, or calls
    more than once, is a `SiteError`."""
    reads = dict(reads or {})
    captured: dict[str, jax.Array] = {}
    replaced = {"hits": 0}

    def interceptor(next_fun, args, kwargs, context):
        path, name = context.module.path, context.method_name
        if replace is not None and replace[0].matches(path, name):
            replaced["hits"] += 1
            if replaced["hits"] > 1:
                raise SiteError(f"site {replace[0].call}: called more than once in one "
                                f"forward of {_module_name(net)}; a site must be one call")
            out = replace[1]
        else:
            out = next_fun(*args, **kwargs)
        for key, s in reads.items():
            if s.matches(path, name):
                if key in captured:
                    raise SiteError(f"site {s.call}: called more than once in one forward of "
                                    f"{_module_name(net)}; a site must be one call")
                captured[key] = _latent(s, out, obs)
        return out

    with nn.intercept_methods(interceptor):
        y = net.apply({"params": params}, obs)
    missing = [s for k, s in reads.items() if k not in captured]
    if replace is not None and not replaced["hits"]:
        missing.append(replace[0])
    if missing:
        raise SiteError(f"site {missing[0].call}: {_module_name(net)} makes no such call; "
                        f"{_listing(net, params, obs)}")
    return y, captured


def edit(net: nn.Module, params, obs: jax.Array, site: Site,
         rewrite: Callable[[jax.Array], jax.Array], *,
         reads: Mapping[str, Site] | None = None,
         reads_after: Mapping[str, Site] | None = None):
    """The forward of `net` with the output z of `site` replaced by `rewrite(z)`. Returns
    (net output, z, {reads before the edit}, {reads_after, of the edited forward}).

    Two traced passes, one program: the first reads z (and `reads`), `rewrite` runs outside
    any module (so it may apply Flax modules of its own: a classifier, an LCWM), and the second
    forward takes its result in the site's place without running the site's method. What
    comes before the site is the same computation in both passes (XLA merges it); what the
    first computes after the site is unused and dropped."""
    _, before = run(net, params, obs, reads={**(reads or {}), _SELF: site})
    z = before.pop(_SELF)
    new = rewrite(z)
    if new.shape != z.shape or new.dtype != z.dtype:
        raise SiteError(f"site {site}: the rewrite returned {new.dtype}{new.shape}, the site "
                        f"gives {z.dtype}{z.shape}")
    y, after = run(net, params, obs, reads=reads_after, replace=(site, new))
    return y, z, before, after


_SELF = "\0site"


def _latent(site: Site, out, obs) -> jax.Array:
    if not isinstance(out, jax.Array) or out.ndim < 1:
        raise SiteError(f"site {site.call}: returns {type(out).__name__}, not an array")
    if out.shape[:-1] != obs.shape[:-1]:
        raise SiteError(f"site {site.call}: returns {out.shape}, not one latent per "
                        f"observation {obs.shape[:-1]} + (width,)")
    return out


def available(net: nn.Module, params, obs_dim: int) -> list[tuple[str, tuple[int, ...]]]:
    """Every method call of one forward of `net` on a (1, obs_dim) observation, in call order:
    (`MODULE_PATH:METHOD`, output shape), outputs that are arrays only (setup excluded)."""
    calls: list[tuple[str, tuple[int, ...]]] = []

    def interceptor(next_fun, args, kwargs, context):
        out = next_fun(*args, **kwargs)
        if context.method_name != "setup" and isinstance(out, jax.Array):
            calls.append((f"{'/'.join(context.module.path)}:{context.method_name}",
                          tuple(out.shape)))
        return out

    def f(p, o):
        with nn.intercept_methods(interceptor):
            return net.apply({"params": p}, o)

    jax.eval_shape(f, params, jax.ShapeDtypeStruct((1, obs_dim), jnp.float32))
    return calls


def _listing(net, params, obs) -> str:
    try:
        calls = available(net, params, obs.shape[-1])
    except Exception:  # noqa: BLE001 - only a hint in an error message
        return "its sites could not be listed"
    one = [f"{c}{list(s[1:])}" for c, s in calls if len(s) == 2]
    return "its sites: " + ", ".join(one[:12]) + (" ..." if len(one) > 12 else "")


def _width(net: nn.Module, params, obs_dim: int, site: Site) -> int:
    out = {}

    def f(p, o):
        _, r = run(net, p, o, reads={"z": site})
        out["shape"] = r["z"].shape
        return r["z"]

    jax.eval_shape(f, params, jax.ShapeDtypeStruct((1, obs_dim), jnp.float32))
    return int(out["shape"][-1])


def check(net: nn.Module, params, obs_dim: int, site: Site | str,
          width: int | None = None) -> tuple[Site, int]:
    """(`site` resolved against `net`, the width of its output): the call exists, is made
    once, gives one latent per drone, the slice fits, and (given `width`, the width an editor
    was fitted on) the output is that wide. Raises `SiteError` (one line) otherwise. Shapes
    only (`jax.eval_shape`): nothing is computed."""
    s = site_of(site)
    w = _width(net, params, obs_dim, s)
    if width is not None and w != width:
        raise SiteError(f"site {s.call}: {_module_name(net)} gives {w} values there, the "
                        f"editor was fitted on {width}")
    return s.with_width(w), w
