"""TOML configuration loaded into typed, validated dataclasses.

Every section is a frozen dataclass; a field's ``metadata`` may give ``min``, ``max``, ``choices``
and ``doc``. :func:`load_config` refuses an unknown key, a wrong type or an out-of-range value with
a :class:`ConfigError` naming the file, the dotted key and what was expected, so a typo in a robot's
config stops the daemon at start-up instead of driving with a default.

Backends are chosen by name (``[motors] backend = "odrive"`` or ``"sim"``, ``[camera] backend =
"opencv"`` or ``"sim"``); nothing is read from the environment or the home directory.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
SIM_DEFAULT = CONFIG_DIR / "sim.toml"
SAMPLE_REAL = CONFIG_DIR / "real_robot.toml"


class ConfigError(ValueError):
    """A configuration file or value is not acceptable. The message names file, key and reason."""

    def __init__(self, source: str, key: str, reason: str):
        self.source, self.key, self.reason = source, key, reason
        super().__init__(f"{source}: {key}: {reason}")


def _f(default: Any = dataclasses.MISSING, *, min: float | None = None, max: float | None = None,
       choices: tuple | None = None, doc: str = "", factory: Any = dataclasses.MISSING) -> Any:
    meta = {"min": min, "max": max, "choices": choices, "doc": doc}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class RobotSection:
    id: str = _f("observer", doc="robot id: the zenoh key prefix intentbot/<id>/...")
    role: str = _f("observer", choices=("observer", "performer", "defender"),
                   doc="what this robot does: observer (infers and watches), performer, defender (acts on the inferred intention: blocks shots and passes, `[defender]`)")


@dataclass(frozen=True)
class BaseSection:
    """Omni-wheel geometry. Wheel i sits at ``wheel_angles_deg[i]`` (robot frame, counter-clockwise
    from +x) at ``base_radius`` m from the centre; its drive direction is tangential,
    counter-clockwise positive."""

    wheel_angles_deg: list[float] = _f(factory=lambda: [60.0, 180.0, 300.0], doc="mounting angles (deg)")
    base_radius: float = _f(0.17, min=0.01, max=2.0, doc="centre to wheel contact (m)")
    wheel_radius: float = _f(0.03, min=0.005, max=0.5, doc="wheel radius (m)")
    max_wheel_speed: float = _f(12.0, min=0.1, max=200.0, doc="wheel limit (rev/s)")
    max_linear_speed: float = _f(1.0, min=0.0, max=10.0, doc="teleop/behaviour clamp (m/s)")
    max_angular_speed: float = _f(4.0, min=0.0, max=50.0, doc="teleop/behaviour clamp (rad/s)")


@dataclass(frozen=True)
class CanSection:
    interface: str = _f("virtual", choices=("socketcan", "virtual", "udp_multicast", "pcan", "kvaser", "slcan", "gs_usb"),
                        doc="python-can interface")
    channel: str = _f("intentbot0", doc="python-can channel (can0, vcan0, a virtual bus name)")
    bitrate: int = _f(1_000_000, min=10_000, max=8_000_000, doc="bit/s (set on the interface by ip link for socketcan)")
    record: str = _f("", doc="record every frame to this file (python-can logger; format by extension: .blf .log .asc .csv)")


@dataclass(frozen=True)
class MotorsSection:
    backend: str = _f("odrive", choices=("odrive",), doc="wheel motor driver; the simulation speaks ODrive CAN too")
    node_ids: list[int] = _f(factory=lambda: [0, 1, 2], doc="ODrive CAN node ids, in wheel order (0..63)")
    control_rate_hz: float = _f(100.0, min=1.0, max=1000.0, doc="setpoint frames per second per wheel")
    heartbeat_period_s: float = _f(0.1, min=0.005, max=5.0, doc="the nodes' heartbeat period")
    heartbeat_miss_periods: int = _f(3, min=1, max=100, doc="a node is missing after this many silent periods")
    arm_timeout_s: float = _f(2.0, min=0.05, max=30.0, doc="time a node gets to confirm closed loop")
    input_mode: str = _f("vel_ramp", choices=("passthrough", "vel_ramp"), doc="ODrive input mode")
    direction: list[int] = _f(factory=lambda: [1, 1, 1], doc="+1/-1 per wheel: motor sign vs. kinematic drive direction")
    realtime_priority: int = _f(0, min=0, max=99, doc="control thread SCHED_FIFO priority (1..99, needs CAP_SYS_NICE); 0 = normal scheduling")
    setpoint_timeout_s: float = _f(0.1, min=0.001, max=5.0, doc="an older wheel setpoint is replaced by zero on the bus (s, > 0); callers refresh every tick")
    max_recoveries: int = _f(3, min=0, max=1000, doc="automatic re-arms after recoverable faults (heartbeat, bus-off, watchdog) per window; then latched")
    stall_s: float = _f(0.5, min=0.0, max=10.0, doc="a wheel sent at least stall_command that turns slower than stall_speed for this long is a fault that latches (s; 0 = no stall check)")
    stall_command: float = _f(0.5, min=0.01, max=1000.0, doc="the stall check's least wheel setpoint (rev/s)")
    stall_speed: float = _f(0.1, min=0.0, max=1000.0, doc="a wheel turning slower than this the way it is sent is standing still for the stall check (rev/s; below stall_command)")
    recovery_window_s: float = _f(60.0, min=1.0, max=86400.0, doc="the sliding window of max_recoveries (s)")
    # ODrive parameters: what `intentbot base configure` writes, and what the activation check reads back
    endpoints_file: str = _f("", doc="the nodes' flat_endpoints.json (SDO ids of their firmware); empty = the shipped table (firmware 0.6.10, hw 6.2.0)")
    require_watchdog: bool = _f(True, doc="refuse to activate unless every node's axis watchdog is on with a timeout <= watchdog_timeout_s")
    watchdog_timeout_s: float = _f(0.2, min=0.01, max=10.0, doc="axis watchdog timeout written by base configure; the longest the activation check accepts (s)")
    vel_limit: float = _f(20.0, min=0.1, max=1000.0, doc="firmware velocity limit written by base configure; a node set higher is refused (rev/s)")
    vel_ramp_rate: float = _f(40.0, min=0.1, max=100000.0, doc="vel_ramp acceleration written by base configure; a node set lower is refused: it brakes at this rate too (rev/s^2)")
    encoder_period_s: float = _f(0.01, min=0.001, max=1.0, doc="encoder estimate period written by base configure (s)")


@dataclass(frozen=True)
class IntrinsicsSection:
    width: int = _f(320, min=16, max=8192, doc="image width (px)")
    height: int = _f(240, min=16, max=8192, doc="image height (px)")
    hfov_deg: float = _f(60.0, min=5.0, max=170.0, doc="used when fx is 0")
    fx: float = _f(0.0, min=0.0, doc="focal length (px); 0 = from hfov_deg")
    fy: float = _f(0.0, min=0.0, doc="focal length (px); 0 = fx")
    cx: float = _f(-1.0, doc="principal point (px); negative = image centre")
    cy: float = _f(-1.0, doc="principal point (px); negative = image centre")
    distortion: list[float] = _f(factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0], min=-100.0, max=100.0,
                                 doc="lens distortion k1, k2, p1, p2, k3 (OpenCV model; `intentbot calibrate-camera`); detections are undistorted with it")


@dataclass(frozen=True)
class MountSection:
    forward: float = _f(0.0, min=-1.0, max=1.0, doc="camera ahead of the robot centre (m)")
    height: float = _f(0.35, min=0.02, max=3.0, doc="optical centre above the floor (m)")
    pitch_deg: float = _f(20.0, min=-45.0, max=89.0, doc="downward tilt (deg)")


@dataclass(frozen=True)
class CameraSection:
    backend: str = _f("sim", choices=("sim", "opencv"), doc="camera implementation")
    device: str = _f("", doc="opencv: index ('0'), /dev/v4l/by-id/... path, video file or image folder")
    fps: float = _f(30.0, min=1.0, max=500.0, doc="frames per second asked of the camera")
    fourcc: str = _f("MJPG", doc="opencv capture FOURCC ('' leaves the driver's default)")
    max_age_s: float = _f(0.2, min=0.001, max=10.0, doc="older frames are stale: perception pauses")
    render: str = _f("rendered", choices=("rendered", "geometric"), doc="sim: rendered pixels or the geometric path")
    auto_exposure: bool = _f(True, doc="opencv device: false locks the exposure at camera.exposure (steady light for the colour thresholds)")
    exposure: float = _f(0.0, min=-100_000.0, max=100_000.0, doc="opencv device: locked exposure in the device's units (V4L2: 100 us steps); needed when auto_exposure is false")
    auto_white_balance: bool = _f(True, doc="opencv device: false locks the white balance at camera.white_balance_k")
    white_balance_k: int = _f(0, min=0, max=15_000, doc="opencv device: locked white balance (K, 2000..15000); needed when auto_white_balance is false")
    backoff_min_s: float = _f(0.1, min=0.001, max=60.0, doc="opencv: first wait before reopening a missing or failed camera (s); doubles per failure")
    backoff_max_s: float = _f(2.0, min=0.001, max=600.0, doc="opencv: longest wait between reopening attempts (s)")
    intrinsics: IntrinsicsSection = _f(factory=IntrinsicsSection)
    mount: MountSection = _f(factory=MountSection)


@dataclass(frozen=True)
class ZenohSection:
    mode: str = _f("peer", choices=("peer", "client", "router"), doc="zenoh session mode")
    listen: list[str] = _f(factory=lambda: ["tcp/127.0.0.1:7447"], doc="endpoints this process listens on")
    connect: list[str] = _f(factory=list, doc="endpoints this process connects to")
    config_file: str = _f("", doc="a zenoh JSON5 config merged first (access control, TLS); scouting stays off")
    allow_unauthenticated: bool = _f(False, doc="let the daemon listen or connect beyond loopback without access control (logs a WARNING at every start)")


@dataclass(frozen=True)
class CommandsSection:
    """How old a command may be when it arrives: its envelope ``stamp`` (wall clock, s) against
    the robot's clock. Needs the operator's and the robot's clocks in sync (chrony/NTP)."""

    max_age_s: float = _f(1.0, min=0.01, max=60.0, doc="a command stamped longer ago than this is refused (s)")
    max_future_s: float = _f(0.5, min=0.0, max=60.0, doc="a command stamped further ahead than this is refused (s)")


@dataclass(frozen=True)
class ColorSection:
    """An HSV box in OpenCV units: H 0..179, S and V 0..255. ``h_min > h_max`` wraps through red."""

    h_min: int = _f(0, min=0, max=179)
    h_max: int = _f(179, min=0, max=179)
    s_min: int = _f(100, min=0, max=255)
    s_max: int = _f(255, min=0, max=255)
    v_min: int = _f(60, min=0, max=255)
    v_max: int = _f(255, min=0, max=255)
    min_area_px: int = _f(6, min=1, max=10_000_000)
    max_count: int = _f(1, min=1, max=64, doc="how many blobs of this colour may be real objects")


def _default_colors() -> dict[str, ColorSection]:
    return {
        "ball": ColorSection(h_min=8, h_max=20, s_min=150, v_min=80),
        "yellow_goal": ColorSection(h_min=23, h_max=35, s_min=150, v_min=80),
        "blue_goal": ColorSection(h_min=105, h_max=125, s_min=150, v_min=60),
        "teammate1": ColorSection(h_min=145, h_max=160, s_min=150, v_min=60),
        "teammate2": ColorSection(h_min=85, h_max=95, s_min=150, v_min=60),
        "performer": ColorSection(h_min=50, h_max=70, s_min=150, v_min=60, max_count=4),
        "observer": ColorSection(h_min=175, h_max=3, s_min=150, v_min=60, max_count=4),
    }


@dataclass(frozen=True)
class PerceptionSection:
    colors: dict[str, ColorSection] = _f(factory=_default_colors, doc="HSV threshold per object name")
    detection_noise_px: float = _f(0.0, min=0.0, max=100.0, doc="sim only: Gaussian noise added to detections")
    drop_rate: float = _f(0.0, min=0.0, max=1.0, doc="sim only: fraction of frames whose detections are dropped")


@dataclass(frozen=True)
class InferenceSection:
    artifact: str = _f("", doc="learned modules (.npz); empty = the shipped artifact")
    beta: float = _f(0.1, min=0.0, max=1.0, doc="reliability step (the paper's beta)")
    memory_s: float = _f(10.0, min=0.0, max=600.0, doc="objects out of view are remembered this long (s)")
    landmark_memory_s: float = _f(30.0, min=0.0, max=600.0, doc="the goals and teammates (which stand still) out of view are remembered this long (s; never less than memory_s), while their uncertainty stays small")
    stall_s: float = _f(2.0, min=0.0, max=60.0, doc="a module loses reliability each evidence period while neither its mean V nor that of a part of its task (a module whose objects are among its own) over the last stall_s (s) is higher than over the stall_s before, unless the performer has arrived; 0 = the paper's rule")
    heading: str = _f("module", choices=("module", "travel"),
                      doc="the performer's heading for each module's value: the one that shows the module its own objects, or the direction the performer travels")


@dataclass(frozen=True)
class DefenderSection:
    """The defender role (``robot.role = "defender"``, :mod:`intentbot.roles.defender`): speeds
    and distances it keeps (m, m/s, rad/s; keep-out radii centre to centre)."""

    strategy: str = _f("intention", choices=("intention", "reactive", "still"),
                       doc="defender: act on the inferred intention, on the ball's observed motion only, or stand still")
    max_speed: float = _f(0.8, min=0.05, max=3.0, doc="defender: translation limit (m/s), also bounded by base.max_linear_speed")
    max_turn: float = _f(1.5, min=0.1, max=10.0, doc="defender: yaw-rate limit while facing the performer (rad/s)")
    standoff_min: float = _f(0.6, min=0.3, max=3.0, doc="defender: nearest blocking point to the ball on the ball-goal line or pass lane (m)")
    standoff_max: float = _f(1.0, min=0.3, max=3.0, doc="defender: farthest blocking point from the ball (m)")
    keepout_performer: float = _f(0.55, min=0.4, max=3.0, doc="defender: never closer to the performer than this, centre to centre (m)")
    keepout_teammate: float = _f(0.5, min=0.4, max=3.0, doc="defender: never closer to a teammate than this, centre to centre (m)")

    def params(self):
        """The role's :class:`intentbot.roles.defender.DefenderParams` fields (a dict)."""
        return {k: getattr(self, k) for k in ("max_speed", "max_turn", "standoff_min", "standoff_max",
                                               "keepout_performer", "keepout_teammate")}


@dataclass(frozen=True)
class Config:
    robot: RobotSection = _f(factory=RobotSection)
    base: BaseSection = _f(factory=BaseSection)
    can: CanSection = _f(factory=CanSection)
    motors: MotorsSection = _f(factory=MotorsSection)
    camera: CameraSection = _f(factory=CameraSection)
    zenoh: ZenohSection = _f(factory=ZenohSection)
    commands: CommandsSection = _f(factory=CommandsSection)
    perception: PerceptionSection = _f(factory=PerceptionSection)
    inference: InferenceSection = _f(factory=InferenceSection)
    defender: DefenderSection = _f(factory=DefenderSection)
    source: str = field(default="<defaults>", compare=False, metadata={"internal": True})

    def intrinsics(self):
        """The camera's :class:`robot.camera_model.Intrinsics`."""
        from robot.camera_model import Intrinsics

        i = self.camera.intrinsics
        base = Intrinsics.from_hfov(i.width, i.height, i.hfov_deg)
        fx = i.fx or base.fx
        fy = i.fy or fx
        cx = base.cx if i.cx < 0 else i.cx
        cy = base.cy if i.cy < 0 else i.cy
        return Intrinsics(i.width, i.height, fx, fy, cx, cy, tuple(i.distortion))

    def mount(self):
        """The camera's :class:`robot.camera_model.CameraMount`."""
        from robot.camera_model import CameraMount

        m = self.camera.mount
        return CameraMount(m.forward, m.height, math.radians(m.pitch_deg))


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, source: str, key: str, meta: dict) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a table, got {type(value).__name__}")
        return _build(tp, value, source, key)
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(source, key, f"expected an array of {_type_name(item_tp)}, got {type(value).__name__}")
        return [_convert(item_tp, v, source, f"{key}[{i}]", meta) for i, v in enumerate(value)]
    if origin is dict:
        _, val_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a table, got {type(value).__name__}")
        return {k: _convert(val_tp, v, source, f"{key}.{k}", meta) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(source, key, f"expected a finite number, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
    lo, hi, choices = meta.get("min"), meta.get("max"), meta.get("choices")
    if lo is not None and value < lo:
        raise ConfigError(source, key, f"expected >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(source, key, f"expected <= {hi}, got {value!r}")
    if choices is not None and value not in choices:
        raise ConfigError(source, key, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _build(cls: type, data: dict, source: str, prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    kwargs = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ConfigError(source, dotted, f"unknown key (expected one of: {', '.join(fields)})")
        f = fields[key]
        tp = hints[key]
        if key == "colors" and cls is PerceptionSection:
            # Colour tables merge over the defaults so a config can retune one object.
            defaults = _default_colors()
            if not isinstance(value, dict):
                raise ConfigError(source, dotted, "expected a table of colour tables")
            merged = dict(defaults)
            for name, table in value.items():
                base = dataclasses.asdict(defaults.get(name, ColorSection()))
                if not isinstance(table, dict):
                    raise ConfigError(source, f"{dotted}.{name}", "expected a table")
                unknown = set(table) - set(base)
                if unknown:
                    raise ConfigError(source, f"{dotted}.{name}.{sorted(unknown)[0]}", f"unknown key (expected one of: {', '.join(base)})")
                base.update(table)
                merged[name] = _build(ColorSection, base, source, f"{dotted}.{name}")
            kwargs[key] = merged
            continue
        kwargs[key] = _convert(tp, value, source, dotted, dict(f.metadata))
    obj = cls(**kwargs)
    _check(obj, source, prefix)
    return obj


def _check(obj: Any, source: str, prefix: str) -> None:
    """Cross-field rules that a single field's metadata cannot say."""
    p = (prefix + ".") if prefix else ""
    if isinstance(obj, DefenderSection) and obj.standoff_min > obj.standoff_max:
        raise ConfigError(source, p + "standoff_min", f"expected <= standoff_max ({obj.standoff_max}), got {obj.standoff_min}")
    if isinstance(obj, BaseSection):
        if not 3 <= len(obj.wheel_angles_deg) <= 8:
            raise ConfigError(source, p + "wheel_angles_deg", f"expected 3 to 8 wheels, got {len(obj.wheel_angles_deg)}")
    if isinstance(obj, MotorsSection):
        for i, n in enumerate(obj.node_ids):
            if not 0 <= n <= 63:
                raise ConfigError(source, f"{p}node_ids[{i}]", f"expected a node id 0..63, got {n}")
        if len(set(obj.node_ids)) != len(obj.node_ids):
            raise ConfigError(source, p + "node_ids", "node ids must be distinct")
        for i, d in enumerate(obj.direction):
            if d not in (1, -1):
                raise ConfigError(source, f"{p}direction[{i}]", f"expected 1 or -1, got {d}")
        if len(obj.direction) != len(obj.node_ids):
            raise ConfigError(source, p + "direction", f"expected {len(obj.node_ids)} entries (one per node), got {len(obj.direction)}")
        if obj.setpoint_timeout_s < 1.0 / obj.control_rate_hz:
            raise ConfigError(source, p + "setpoint_timeout_s",
                              f"expected at least one control period (1/control_rate_hz = {1.0 / obj.control_rate_hz:g} s), "
                              f"got {obj.setpoint_timeout_s!r}")
        if obj.watchdog_timeout_s < 2.0 / obj.control_rate_hz:
            raise ConfigError(source, p + "watchdog_timeout_s", f"expected >= two setpoint periods ({2.0 / obj.control_rate_hz:.3f} s "
                                                                 f"at control_rate_hz {obj.control_rate_hz:g}), got {obj.watchdog_timeout_s:g}")
    if isinstance(obj, IntrinsicsSection):
        if len(obj.distortion) != 5:
            raise ConfigError(source, p + "distortion", f"expected 5 numbers (k1, k2, p1, p2, k3), got {len(obj.distortion)}")
    if isinstance(obj, CameraSection):
        if obj.backend == "opencv" and not obj.device.strip():
            raise ConfigError(source, p + "device", "expected a device index, a /dev path, a video file or an image folder for the opencv backend")
        if not obj.auto_exposure and obj.exposure == 0.0:
            raise ConfigError(source, p + "exposure", "expected the exposure to lock at (device units, not 0) when auto_exposure is false")
        if not obj.auto_white_balance and not 2000 <= obj.white_balance_k <= 15_000:
            raise ConfigError(source, p + "white_balance_k",
                              f"expected 2000..15000 K when auto_white_balance is false, got {obj.white_balance_k}")
        if obj.backoff_min_s > obj.backoff_max_s:
            raise ConfigError(source, p + "backoff_max_s", f"expected >= backoff_min_s ({obj.backoff_min_s}), got {obj.backoff_max_s}")
        if obj.backend == "sim" and any(obj.intrinsics.distortion):
            raise ConfigError(source, p + "intrinsics.distortion",
                              "expected zeros for the sim backend (the simulated camera renders an undistorted pinhole image)")
    if isinstance(obj, MotorsSection) and obj.stall_speed >= obj.stall_command:
        raise ConfigError(source, p + "stall_speed", f"expected below stall_command ({obj.stall_command:g} rev/s), got {obj.stall_speed:g}")
    if isinstance(obj, Config):
        if obj.motors.vel_limit < obj.base.max_wheel_speed:
            raise ConfigError(source, "motors.vel_limit", f"expected >= base.max_wheel_speed ({obj.base.max_wheel_speed:g} rev/s), "
                                                          f"got {obj.motors.vel_limit:g}")
        if len(obj.motors.node_ids) != len(obj.base.wheel_angles_deg):
            raise ConfigError(source, "motors.node_ids",
                              f"expected {len(obj.base.wheel_angles_deg)} node ids (one per wheel in base.wheel_angles_deg), got {len(obj.motors.node_ids)}")


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Validate a parsed TOML document into a :class:`Config`."""
    cfg = _build(Config, data, source)
    return dataclasses.replace(cfg, source=source)


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a TOML file; ``None`` loads the embedded simulation default."""
    path = Path(path) if path is not None else SIM_DEFAULT
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(str(path), "<file>", f"not valid TOML: {exc}") from None
    return config_from_dict(data, str(path))


def describe(cls: type = Config, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, type, default, doc) rows for documentation."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("internal"):
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            rows += describe(tp, key)
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        rows.append((key, _type_name(tp), repr(default), f.metadata.get("doc", "")))
    return rows
