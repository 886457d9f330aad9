"""The policy artifact: a run directory written by `lae train-policy` (or `lae pick-checkpoint`,
or `lae distill-policy`) whose manifest (kind "policy") records the network; the shipped one
is `lae_jax/assets/policy`.

    actor, policy_cfg, manifest = load_policy(run_dir)   # the attention network's runs
    actor, net, manifest = load_policy_network(run_dir)  # any network (`lae_jax.networks`)
    fp = policy_fingerprint(actor)                       # what editors and configurations name

The attention network's manifests hold its `PolicyConfig` under config 'policy' (and the
parameters {'actor', 'critic'}); another network's hold config 'network' {'name', 'config'}
(`lae_jax.networks.describe`) and the parameters {'actor'}.
"""

from __future__ import annotations

from pathlib import Path

import jax

from lae_jax import networks
from lae_jax.assets import shipped
from lae_jax.errors import ArtifactError
from lae_jax.policy import Actor, PolicyConfig, init_policy
from lae_jax.run_artifact import check_manifest, load_params, params_fingerprint, read_manifest


def load_policy_network(run_dir=None):
    """(actor params, network (a Flax module), manifest) of a policy run directory (default:
    shipped). The parameters are checked against the network recorded in the manifest."""
    run_dir = Path(run_dir) if run_dir is not None else shipped("policy")
    manifest = read_manifest(run_dir)
    if manifest.get("kind") != "policy":
        raise ArtifactError(f"{run_dir}: artifact kind is {manifest.get('kind')!r}, "
                            "expected 'policy'")
    spec = manifest["config"].get("network")
    if spec is not None:
        try:
            net = networks.build(spec.get("name"), spec.get("config"))
        except (TypeError, ValueError) as e:
            raise ArtifactError(f"{run_dir}: manifest network: {e}") from None
        like = {"actor": networks.init(net, jax.random.PRNGKey(0))}
        return load_params(run_dir, like=like)["actor"], net, manifest
    pcfg_dict = manifest["config"].get("policy")
    if pcfg_dict is None:
        raise ArtifactError(f"{run_dir}: manifest config has no 'policy' (network) section")
    pcfg = PolicyConfig(**pcfg_dict)
    check_manifest(manifest, "policy", {"policy": pcfg.to_dict()})
    like = init_policy(jax.random.PRNGKey(0), pcfg)
    params = load_params(run_dir, like=like)
    return params["actor"], Actor(pcfg), manifest


def load_policy(run_dir=None):
    """(actor params, PolicyConfig, manifest) of an attention-network policy run directory
    (default: shipped); another network's run is an `ArtifactError` (`load_policy_network`
    loads any)."""
    actor, net, manifest = load_policy_network(run_dir)
    if not isinstance(net, Actor):
        raise ArtifactError(f"{run_dir}: a policy of network "
                            f"{networks.describe(net)[0]!r}, not the attention network this "
                            "needs")
    return actor, net.cfg, manifest


def save_network_policy(run_dir, actor, net, config: dict, metrics: dict,
                        extra: dict | None = None) -> dict:
    """Write a policy run of a network other than the attention one: params {'actor'} and
    the manifest (config: `config` plus 'network'). Returns the manifest."""
    from lae_jax.run_artifact import save_params, write_manifest

    name, net_cfg = networks.describe(net)
    save_params(run_dir, {"actor": actor})
    return write_manifest(run_dir, "policy", {**config, "network": {"name": name,
                                                                    "config": net_cfg}},
                          metrics, extra)


def policy_fingerprint(actor_params) -> str:
    """The identity of a policy for the artifacts bound to it (evaluation configurations, the
    editor): `lae_jax.run_artifact.params_fingerprint` of the actor parameters alone."""
    return params_fingerprint(jax.device_get(actor_params))
