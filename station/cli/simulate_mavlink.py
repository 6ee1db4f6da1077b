"""``station simulate mavlink``: a simulated ArduPilot/PX4 vehicle on TCP or UDP until Ctrl-C."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from station.cli.thermal_args import add_thermal_args, thermal_options


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mavlink",
        help="a simulated ArduPilot or PX4 vehicle on TCP or UDP loopback",
        description="Run a simulated MAVLink vehicle (HEARTBEAT, AUTOPILOT_VERSION, "
        "HIGHRES_IMU/SCALED_IMU/RAW_IMU corrected with its calibration parameters, the "
        "parameter protocol). TCP by default: connect with mavlink:tcp:HOST:PORT. "
        "--udp-out HOST:PORT sends to a listening station, like SITL's --out or "
        "mavproxy --out (connect with mavlink:udpin:HOST:PORT); --udp listens on UDP "
        "--host:--port for a station that sends first (mavlink:udpout:HOST:PORT). "
        "Runs until Ctrl-C.",
    )
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (UDP: and send from) (127.0.0.1)"
    )
    parser.add_argument(
        "--port", type=int, default=5760, help="TCP (or --udp) port (5760; 0 = any free)"
    )
    parser.add_argument(
        "--udp-out",
        metavar="HOST:PORT",
        default=None,
        help="speak UDP and send to a station listening at HOST:PORT (e.g. 127.0.0.1:14550)",
    )
    parser.add_argument(
        "--udp",
        action="store_true",
        help="speak UDP and listen on --host:--port (with --udp-out: both)",
    )
    parser.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot")
    parser.add_argument("--rate", type=float, default=200.0, help="IMU sample rate, Hz (200)")
    parser.add_argument("--speed", type=float, default=1.0, help="device clock / wall clock (1)")
    parser.add_argument("--seed", type=int, default=1, help="random seed of the IMU errors (1)")
    parser.add_argument(
        "--imus", type=int, default=None, choices=(1, 2, 3), help="IMU count (ArduPilot 3, PX4 2)"
    )
    parser.add_argument(
        "--board-rotation",
        type=int,
        default=0,
        metavar="N",
        help="AHRS_ORIENTATION / SENS_BOARD_ROT (0; ArduPilot 100-102 = custom)",
    )
    parser.add_argument(
        "--custom-rpy",
        default="0,0,0",
        metavar="R,P,Y",
        help="ArduPilot custom rotation roll,pitch,yaw in degrees (CUST_ROT1_* / AHRS_CUSTOM_*)",
    )
    parser.add_argument(
        "--board-trims",
        default="0,0,0",
        metavar="X,Y,Z",
        help="PX4 SENS_BOARD_X/Y/Z_OFF in degrees",
    )
    parser.add_argument(
        "--px4-swap-slots",
        action="store_true",
        help="PX4: IMU 0 calibrated in slot 1 and IMU 1 in slot 0 (connect with accel_id=)",
    )
    parser.add_argument(
        "--reboot-s", type=float, default=2.5, help="seconds the link is down on a reboot (2.5)"
    )
    parser.add_argument(
        "--no-highres", action="store_true", help="send no HIGHRES_IMU (SCALED_IMU* only)"
    )
    parser.add_argument(
        "--fresh", action="store_true", help="factory parameters instead of an earlier calibration"
    )
    parser.add_argument(
        "--refuse", action="append", default=[], metavar="NAME", help="refuse writes of NAME"
    )
    parser.add_argument(
        "--unplug-after",
        type=float,
        default=None,
        metavar="S",
        help="drop each client after S s (UDP: fall silent after S s)",
    )
    parser.add_argument(
        "--lowpass", type=float, default=None, metavar="HZ", help="low-pass the stream (off)"
    )
    parser.add_argument("--truth", metavar="FILE", help="write the IMUs' true intrinsics (JSON)")
    # the IMUs' temperature (each IMU its own offset curves over it): a thermal session
    add_thermal_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from drivers.simulated.mavlink_vehicle import MavlinkVehicle, VehicleConfig
    from station.errors import InputError

    if args.rate <= 0 or args.speed <= 0:
        raise InputError("--rate and --speed must be positive")
    udp_out = None
    if args.udp_out is not None:
        host, sep, port = args.udp_out.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError(
                f"--udp-out {args.udp_out!r}: give HOST:PORT", hint="e.g. --udp-out 127.0.0.1:14550"
            )
        udp_out = (host, int(port))

    def triple(text: str, option: str) -> tuple[float, float, float]:
        try:
            a, b, c = (float(x) for x in text.split(","))
        except ValueError:
            raise InputError(f"{option} {text!r}: give three numbers, e.g. 0,0,90") from None
        return a, b, c

    config = VehicleConfig(
        flavour=args.flavour,
        rate_hz=args.rate,
        speed=args.speed,
        seed=args.seed,
        imus=args.imus,
        highres=not args.no_highres,
        fresh=args.fresh,
        refuse={name: f"{name} is locked" for name in args.refuse},
        unplug_after_s=args.unplug_after,
        lowpass_hz=args.lowpass,
        board_rotation=args.board_rotation,
        custom_rpy=triple(args.custom_rpy, "--custom-rpy"),
        board_trims=triple(args.board_trims, "--board-trims"),
        px4_swap_slots=args.px4_swap_slots,
        reboot_s=args.reboot_s,
        thermal=thermal_options(args),
    )
    try:
        vehicle = MavlinkVehicle(
            config, host=args.host, port=args.port, udp=args.udp, udp_out=udp_out
        )
    except OSError as exc:  # --udp-out host that does not resolve
        raise InputError(f"--udp-out {args.udp_out!r}: {exc.strerror or exc}") from None
    try:
        vehicle.start()
    except OSError as exc:
        proto = "UDP" if vehicle.transport == "udp" else "TCP"
        raise InputError(
            f"cannot listen on {proto} {args.host}:{args.port}: {exc.strerror or exc}",
            hint="pick another --port (0 = any free port)",
        ) from None
    if args.truth:
        with open(args.truth, "w", encoding="utf-8") as fh:
            truth: dict = {"flavour": args.flavour, "imus": vehicle.truth()}
            if config.thermal:  # each IMU's offset curves over temperature
                truth["thermal"] = [m.truth.to_json() for m in vehicle.thermal_models]
            json.dump(truth, fh, indent=2)
    if vehicle.transport == "tcp":
        where = f"on {vehicle.url}"
    elif vehicle.udp_out is not None:
        where = (
            f"on UDP, sending to {vehicle.udp_out[0]}:{vehicle.udp_out[1]} from port {vehicle.port}"
        )
        if vehicle.listen_url:
            where += f" (also listening: mavlink:{vehicle.listen_url}?profile={args.flavour})"
    else:
        where = f"on UDP, listening on {args.host}:{vehicle.port}"
    options = f"profile={args.flavour}"
    if args.flavour == "px4" and args.px4_swap_slots:
        # PX4 has no parameter with its sensors' ids: the driver would assume slot order
        options += "&accel_id=" + ",".join(str(i) for i in vehicle.detected_acc)
        options += "&gyro_id=" + ",".join(str(i) for i in vehicle.detected_gyro)
    heat = f", temperature {args.thermal}" if config.thermal else ""
    print(
        f"simulated {args.flavour} vehicle {where} ({vehicle.config.imus} IMU, {args.rate:g} Hz, "
        f"speed {args.speed:g}{heat}); device string: mavlink:{vehicle.url}?{options}",
        flush=True,
    )

    def on_term(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)  # `kill` stops it as cleanly as Ctrl-C
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        vehicle.stop()
    return 0
