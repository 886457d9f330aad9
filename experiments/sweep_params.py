"""What `lae sweep` can vary, and the settings of each value.

    spec = param_spec("horizon")                  # a Param: evaluated ("eval") or refitted ("fit")
    values = parse_values("horizon", "50,100")    # [50, 100]; one line on a bad value
    cfg_100 = settings_of(spec, PipelineConfig(), 100)
    current_of(spec, PipelineConfig())            # the value in a PipelineConfig

Evaluation settings (`threshold`, `gain`) set a field of the editor's EditorConfig; fitted
settings set fields of the PipelineConfig its editor is refitted with: the collection's H, m
and n, the site, the LCWM's kind, the number of collection configurations, Table I's edit
strategies by their stable names (`STRATEGY_ROWS`, and `GAIN_ROW`), and any strategy's
hyper-parameter as `strategies.<name>.<field>`.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable

from envs import ConfigError
from experiments import paper
from experiments.pipeline import GAIN_CONFIGS, PipelineConfig


@dataclasses.dataclass(frozen=True)
class Param:
    kind: str  # "eval": the same editor evaluated per value; "fit": refitted per value
    parse: Callable
    # the EditorConfig field (eval), or the dotted PipelineConfig fields (fit), it sets
    field: str | tuple[str, ...] | None
    # The paper's (collisions, zero-collision trajectories, success) for a value, None = not
    # given (Sec. V-D and Table I; 2,600 configurations, base 5,623 collisions).
    paper: dict = dataclasses.field(default_factory=dict)
    # fit params without a single field: (PipelineConfig, value) -> the PipelineConfig of that
    # value, and PipelineConfig -> its current value
    settings: Callable | None = None
    current: Callable | None = None


# Table I's edit strategies (Sec. V-C) by their stable names: the LCWM in its two variants and
# the five alternatives of `lae_jax.strategies`; past the paper, GAIN_ROW: the GRU LCWM's edit
# at the gain the outcome-trained head chooses (the pipeline's stage 3, the shipped editor).
STRATEGY_ROWS = tuple(paper.table1())
GAIN_ROW = "gain"
TABLE1_PAPER = {k: paper.triple(v) for k, v in paper.table1().items()}


def _strategy(name: str) -> str:
    if name not in STRATEGY_ROWS + (GAIN_ROW,):
        raise ValueError(f"strategy: must be one of {STRATEGY_ROWS + (GAIN_ROW,)}, got {name!r}")
    return name


def strategy_config(cfg: PipelineConfig, name: str) -> PipelineConfig:
    """A Table I row's PipelineConfig: lcwm_gru -> strategy lcwm, lcwm_kind gru, no gain stage;
    gain -> the same with the gain stage over `cfg.gain_configs` configurations (default
    the pipeline's GAIN_CONFIGS)."""
    if name == GAIN_ROW:
        n = GAIN_CONFIGS if cfg.gain_configs is None else cfg.gain_configs
        return dataclasses.replace(cfg, strategy="lcwm", lcwm_kind="gru", gain_configs=n)
    if name.startswith("lcwm_"):
        return dataclasses.replace(cfg, strategy="lcwm", lcwm_kind=name[len("lcwm_"):],
                                   gain_configs=None)
    return dataclasses.replace(cfg, strategy=name, gain_configs=None)


def strategy_row(cfg: PipelineConfig) -> str:
    """The Table I row name of a PipelineConfig's strategy."""
    if cfg.gain_configs:
        return GAIN_ROW
    return f"lcwm_{cfg.lcwm_kind}" if cfg.strategy == "lcwm" else cfg.strategy


PARAMS: dict[str, Param] = {
    "threshold": Param("eval", float, "threshold"),
    "gain": Param("eval", float, "gain"),
    "horizon": Param("fit", int, ("collect.horizon_h",), paper.ablation("horizon", int)),
    "lookahead": Param("fit", int, ("collect.lookahead_m",), paper.ablation("lookahead", int)),
    "history": Param("fit", int, ("collect.history_n", "editing.history_n"),
                     paper.ablation("history", int)),
    "site": Param("fit", str, ("editing.site",), paper.ablation("site")),
    "lcwm": Param("fit", str, ("lcwm_kind",), paper.ablation("lcwm")),
    "collect_configs": Param("fit", int, ("collect_configs",)),
    "strategy": Param("fit", _strategy, None, TABLE1_PAPER,
                      strategy_config, strategy_row),
}


def _strategy_field(param: str):
    """The type of a dotted `strategies.<name>.<field>` of PipelineConfig, else None."""
    parts = param.split(".")
    if len(parts) != 3 or parts[0] != "strategies":
        return None
    owner = typing.get_type_hints(PipelineConfig)["strategies"]
    sub = typing.get_type_hints(owner).get(parts[1])
    if sub is None or not dataclasses.is_dataclass(sub):
        return None
    return typing.get_type_hints(sub).get(parts[2])


def param_spec(param: str) -> Param:
    """The sweep of `param`: one of PARAMS, or a strategy's hyper-parameter
    `strategies.<name>.<field>` (fitted per value; pair it with `--set strategy=<name>`)."""
    if param in PARAMS:
        return PARAMS[param]
    kind = _strategy_field(param)
    if kind not in (int, float, str):
        raise ConfigError(f"--param: must be one of {sorted(PARAMS)} or a strategy's "
                          f"hyper-parameter strategies.<name>.<field> (e.g. "
                          f"strategies.sae.scale), got {param!r}")
    return Param("fit", kind, (param,))


def _get(cfg, path: str):
    for part in path.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _replace(cfg, updates: dict):
    """A copy of the frozen dataclass `cfg` with the dotted fields of `updates` set, all at
    once (a config that checks one field against another sees only the final values)."""
    nested: dict[str, dict] = {}
    flat = {}
    for path, value in updates.items():
        head, _, rest = path.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[head] = value
    flat.update({head: _replace(getattr(cfg, head), sub) for head, sub in nested.items()})
    return dataclasses.replace(cfg, **flat)


def settings_of(spec: Param, cfg: PipelineConfig, value) -> PipelineConfig:
    """The PipelineConfig of a fitted setting's value."""
    if spec.settings is not None:
        return spec.settings(cfg, value)
    return _replace(cfg, dict.fromkeys(spec.field, value))


def current_of(spec: Param, cfg: PipelineConfig):
    """A fitted setting's value in `cfg`."""
    return spec.current(cfg) if spec.current is not None else _get(cfg, spec.field[0])


def parse_values(param: str, text: str) -> list:
    """'5,10,15' -> [5, 10, 15] for `param`; a clear error on an unknown param or bad value."""
    spec = param_spec(param)
    parts = [v.strip() for v in str(text).split(",") if v.strip()]
    if not parts:
        raise ConfigError("--values: give at least one value, comma-separated")
    try:
        values = [spec.parse(v) for v in parts]
    except ValueError as e:
        raise ConfigError(f"--values: {e}") from e
    if len(set(values)) != len(values):
        raise ConfigError(f"--values: {values} repeats a value")
    return values
