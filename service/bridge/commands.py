"""The command-line side of the bridge: `dexsafe stream`, `dexsafe bridge`, `dexsafe robot-sim`, `train --stream`.

`service/cli/main.py` registers these parsers (`add_parsers`) and hands their commands to `run`.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from service.bridge.config import BridgeConfig, RobotSimConfig, StreamConfig
from service.config import ConfigError, apply_override, format_validation_error

COMMANDS = ("stream", "bridge", "robot-sim")
M = TypeVar("M", bound=BaseModel)


def _add_common(p: argparse.ArgumentParser, *, key: bool = True) -> None:
    p.add_argument("--robot", required=True, help="robot name: the keys are dexsafe/ROBOT/...")
    if key:
        p.add_argument(
            "--key", metavar="FILE", default=None, help="file holding the HMAC key (else $DEXSAFE_BRIDGE_KEY)"
        )
        p.add_argument(
            "--insecure", action="store_true", help="no key: policies travel unauthenticated (never on a real robot)"
        )
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    p.add_argument(
        "--zenoh-config", default=None, metavar="FILE", help="Zenoh JSON5 config (default deploy/zenoh/peer.json5)"
    )
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="override a setting"
    )


def _add_plant(p: argparse.ArgumentParser, what: str) -> None:
    """The simulated plant's options (issue 35, item 1): as env.plant_scale / plant_delay / plant_seed."""
    p.add_argument(
        "--plant-scale", type=float, default=None, metavar="P",
        help=f"{what}: every mass, inertia, damping, armature and servo kp scaled by a factor in [1 - P, 1 + P], "
        "drawn per episode (0 <= P < 1; default 0, the model)",
    )  # fmt: skip
    p.add_argument(
        "--plant-delay", type=int, default=None, metavar="K",
        help=f"{what}: each command applied K control steps late (K >= 0; default 0)",
    )  # fmt: skip
    p.add_argument("--plant-seed", type=int, default=None, metavar="S", help=f"{what}: seed of the plants (default 0)")


def _plant_settings(args: argparse.Namespace) -> dict[str, Any]:
    given = {"plant_scale": args.plant_scale, "plant_delay": args.plant_delay, "plant_seed": args.plant_seed}
    return {k: v for k, v in given.items() if v is not None}


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("stream", help="publish a run's policy (and with --follow each new one) to a robot bridge")
    p.add_argument("run_dir", help="a run directory")
    p.add_argument("--follow", action="store_true", help="keep watching the run: publish every new checkpoint")
    _add_common(p)

    p = sub.add_parser("bridge", help="the robot-side bridge: runs streamed policies with the shield")
    _add_common(p)
    p.add_argument("--sim", action="store_true", help="also start `dexsafe robot-sim` for this robot (a demo)")
    p.add_argument("--stream", metavar="RUN_DIR", default=None, help="with --sim: also stream this run's policy")
    _add_plant(p, "with --sim, the simulated robot")
    p.add_argument(
        "--shield-knows-delay",
        action="store_true",
        help="tell the shield the robot's latency (control_delay; with --sim, --plant-delay's K)",
    )

    p = sub.add_parser("robot-sim", help="the simulated robot: the MuJoCo hand publishing joint states at 100 Hz")
    _add_common(p, key=False)
    p.add_argument("--episodes", type=int, default=None, help="episodes to run, then exit (default: until stopped)")
    p.add_argument("--out", default=None, metavar="JSON", help="write per-episode results and round trips here")
    _add_plant(p, "the simulated robot")


def add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stream", metavar="ROBOT", default=None, help="publish each policy training writes to this robot")
    p.add_argument(
        "--key", metavar="FILE", default=None, help="with --stream: HMAC key file (else $DEXSAFE_BRIDGE_KEY)"
    )
    p.add_argument("--insecure", action="store_true", help="with --stream: publish unsigned policies")


def build(model: type[M], base: dict[str, Any], args: argparse.Namespace) -> M:
    """`model` from its defaults, `base`, the Zenoh options and the `--set` overrides, validated."""
    # A nested config's default that sets fields (the bridge's shield: enabled) is the base of its overrides:
    # otherwise `--set shield.lead_time=0.1` would build ShieldConfig(lead_time=0.1), with the shield off.
    tree: dict[str, Any] = {}
    for name, field in model.model_fields.items():
        default = field.default_factory() if field.default_factory is not None else None  # type: ignore[call-arg]
        if isinstance(default, BaseModel) and default.model_fields_set:
            tree[name] = default.model_dump(include=default.model_fields_set)
    for name, value in base.items():
        tree = _merge_into(tree, name, value)
    zenoh: dict[str, Any] = {}
    if args.listen is not None:
        zenoh["listen"] = args.listen
    if args.connect is not None:
        zenoh["connect"] = args.connect
    if args.zenoh_config is not None:
        zenoh["config_file"] = args.zenoh_config
    if zenoh:
        default = model.model_fields["zenoh"].default_factory()  # type: ignore[misc,call-arg]
        tree["zenoh"] = default.model_dump(mode="json") | zenoh
    for assignment in args.overrides:
        tree = apply_override(tree, assignment)
    return _validate(model, tree)


def _validate(model: type[M], tree: dict[str, Any]) -> M:
    try:
        return model.model_validate(tree)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, model)) from None


def _merge_into(tree: dict[str, Any], name: str, value: Any) -> dict[str, Any]:
    if isinstance(value, dict) and isinstance(tree.get(name), dict):
        return tree | {name: tree[name] | value}
    return tree | {name: value}


def _key(args: argparse.Namespace) -> bytes | None:
    from service.bridge.wire import load_key

    key = load_key(args.key)
    if key is None and not args.insecure:
        raise ConfigError(
            "no HMAC key: give --key FILE or set $DEXSAFE_BRIDGE_KEY (or --insecure, never on a real robot)"
        )
    if key is not None and args.insecure:
        raise ConfigError("--insecure and a key exclude each other")
    return key


def run(args: argparse.Namespace) -> int:
    if args.command == "stream":
        return _stream(args)
    if args.command == "bridge":
        return _bridge(args)
    if args.command == "robot-sim":
        return _robot_sim(args)
    raise AssertionError(args.command)


def _stream(args: argparse.Namespace) -> int:
    import signal

    from service.bridge.publisher import stream

    config = build(StreamConfig, {"robot": args.robot}, args)
    key = _key(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    version = stream(Path(args.run_dir), config, key, follow=args.follow, stop=stop)
    print(f"dexsafe: stream stopped (last version v{version})", flush=True)
    return 0


def _bridge(args: argparse.Namespace) -> int:
    from service.bridge.bridge import bridge_main

    plant = _plant_settings(args)
    if plant and not args.sim:
        raise ConfigError(
            "--plant-scale/--plant-delay/--plant-seed go with --sim: they make the simulated robot differ from the "
            "model (a real robot's latency is told with --set control_delay=K --shield-knows-delay)"
        )
    base: dict[str, Any] = {"robot": args.robot}
    if plant.get("plant_delay"):
        base["control_delay"] = plant["plant_delay"]  # the latency the bridge is told, if its shield is
    if args.shield_knows_delay:
        base["shield"] = {"knows_delay": True}
    config = build(BridgeConfig, base, args)
    key = _key(args)
    if args.stream and not args.sim:
        raise ConfigError("--stream RUN_DIR goes with --sim (otherwise run `dexsafe stream` yourself)")
    if args.sim:  # a bad plant fails here, not in the child
        _validate(RobotSimConfig, {"robot": args.robot, **plant})
    children: list[subprocess.Popen[bytes]] = []
    try:
        if args.sim:
            children = _start_demo(args, config)
        return bridge_main(config, key, insecure=args.insecure)
    finally:
        for child in children:
            child.terminate()
        for child in children:
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()


def _start_demo(args: argparse.Namespace, config: BridgeConfig) -> list[subprocess.Popen[bytes]]:
    """`bridge --sim`: the simulated robot (and with --stream the publisher) as child processes that connect
    to the bridge's first listen endpoint."""
    if not config.zenoh.listen:
        raise ConfigError("--sim needs the bridge to listen on an endpoint (--listen tcp/127.0.0.1:PORT)")
    endpoint = config.zenoh.listen[0]
    base = [sys.executable, "-m", "service.cli"]
    common = ["--robot", config.robot, "--connect", endpoint, "--zenoh-config", str(config.zenoh.config_file)]
    sim = [*base, "robot-sim", *common, "--set", f"constraint={_json(config.constraint)}"]
    for name, value in _plant_settings(args).items():
        sim += [f"--{name.replace('_', '-')}", str(value)]
    children = [subprocess.Popen(sim)]
    if args.stream:
        key = ["--key", args.key] if args.key else (["--insecure"] if args.insecure else [])
        children.append(subprocess.Popen([*base, "stream", args.stream, *common, *key]))
    return children


def _json(model: BaseModel) -> str:
    return model.model_dump_json()


def _robot_sim(args: argparse.Namespace) -> int:
    from service.bridge.robot_sim import robot_sim_main

    base: dict[str, Any] = {"robot": args.robot}
    if args.episodes is not None:
        base["episodes"] = args.episodes
    base |= _plant_settings(args)
    config = build(RobotSimConfig, base, args)
    return robot_sim_main(config, Path(args.out) if args.out else None)


def start_train_stream(args: argparse.Namespace, run_dir: Path) -> Callable[[], None]:
    """`train --stream ROBOT`: a publisher that follows the run directory from a thread; returns `finish`."""
    from service.bridge.publisher import stream_in_background

    key = _key(args)
    config = StreamConfig.model_validate({"robot": args.stream})
    return stream_in_background(run_dir, config, key)
