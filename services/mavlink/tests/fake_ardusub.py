"""An ArduSub stand-in made with pymavlink (an implementation of MAVLink independent of the
Rust `mavlink` crate), for the tests of `breadcrumb-mavlink`.

It plays the autopilot (system 1, component 1) over UDP (`--udp PORT`: datagrams to
127.0.0.1:PORT, where the link listens) or a serial pseudo-terminal (`--pty`: it opens one and
prints `PTY <path>` for the link to open). It sends a heartbeat a second (a submarine, disarmed
in MANUAL at first) and ATTITUDE at 50 Hz (a constant roll, pitch and yaw), answers
VFR_HUD at about 4 Hz (a depth of 2.5 m), answers
COMMAND_LONG (arming, the mode, the gripper) with COMMAND_ACK, and records what the link sends.
On a `quit` line on standard input (or after `--seconds`) it prints `REPORT <json>` and exits.
"""

import argparse
import json
import math
import os
import select
import socket
import sys
import time
import tty

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

ROLL, PITCH, YAW = math.radians(5.0), math.radians(-3.0), math.radians(30.0)
GUIDED, MANUAL = 4, 19
DEPTH = 2.5  # metres below the surface


def quaternion(roll, pitch, yaw):
    """`ned_from_frd` of roll, pitch and yaw applied z-y-x, as w, x, y, z."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


class Udp:
    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.to = ("127.0.0.1", port)

    def write(self, b):
        try:
            self.sock.sendto(b, self.to)
        except OSError:
            pass  # the link not listening yet

    def fileno(self):
        return self.sock.fileno()

    def read(self):
        try:
            return self.sock.recv(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return b""


class Pty:
    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)

    def write(self, b):
        try:
            os.write(self.master, b)
        except OSError:
            pass

    def fileno(self):
        return self.master

    def read(self):
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return b""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--udp", type=int)
    ap.add_argument("--pty", action="store_true")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--deny-gripper-after", type=int, default=1 << 30,
                    help="answer DENIED to the gripper commands after this many")
    ap.add_argument("--deny-arm", action="store_true", help="answer DENIED to arming")
    ap.add_argument("--quaternion", action="store_true",
                    help="send the attitude as ATTITUDE_QUATERNION (made here from the angles, "
                         "z-y-x, the aerospace convention) instead of ATTITUDE")
    ap.add_argument("--foreign", action="store_true",
                    help="a heartbeat of PX4 on a quadrotor, not of ArduSub")
    ap.add_argument("--garbage", action="store_true",
                    help="line noise: random bytes (no start-of-frame byte), and a frame of a "
                         "message no dialect has, between the messages, every 100 ms")
    args = ap.parse_args()
    port = Pty() if args.pty else Udp(args.udp)
    if args.pty:
        print(f"PTY {port.path}", flush=True)
    mav = mavlink2.MAVLink(port, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    start = time.monotonic()
    boot_ms = lambda: int((time.monotonic() - start) * 1000)  # noqa: E731
    state = {"armed": False, "mode": MANUAL, "grips": 0}
    seen = {}
    kept = {"VISION_POSITION_ESTIMATE": [], "SET_POSITION_TARGET_LOCAL_NED": [],
            "COMMAND_LONG": [], "HEARTBEAT": [], "SET_GPS_GLOBAL_ORIGIN": []}
    next_hb, next_att = 0.0, 0.0
    stdin_open = True
    while time.monotonic() - start < args.seconds:
        now = time.monotonic() - start
        if now >= next_hb:
            next_hb += 1.0
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if state["armed"]:
                base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            if args.foreign:
                mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                   base, state["mode"], mavlink2.MAV_STATE_ACTIVE)
            else:
                mav.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                   base, state["mode"], mavlink2.MAV_STATE_ACTIVE)
        if now >= next_att:
            next_att += 0.02
            if int(now * 50) % 12 == 0:
                # ArduSub's depth: the pressure sensor's, as a negative altitude (about 4 Hz).
                mav.vfr_hud_send(0.0, 0.0, 30, 0, -DEPTH, 0.0)
            if args.quaternion:
                mav.attitude_quaternion_send(boot_ms(), *quaternion(ROLL, PITCH, YAW), 0.0, 0.0, 0.0)
            else:
                mav.attitude_send(boot_ms(), ROLL, PITCH, YAW, 0.0, 0.0, 0.0)
            if args.garbage and int(now * 50) % 5 == 0:
                # No start-of-frame byte among them: a noise byte that looks like one makes
                # any parser take the next bytes as a frame, and the real frame they hold is
                # lost (as on a real line); that loss is not what this checks.
                port.write(bytes(b for b in os.urandom(37) if b not in (0xFD, 0xFE)))
                # A MAVLink 2 frame of message 42424 (no dialect's), its checksum made up.
                port.write(bytes([0xFD, 4, 0, 0, 7, 1, 1, 0xB8, 0xA5, 0x00, 1, 2, 3, 4, 0x12, 0x34]))
                # And a frame the noise destroyed: its sequence number is used, nothing arrives.
                mav.seq = (mav.seq + 1) % 256
        fds = [port] + ([sys.stdin] if stdin_open else [])
        ready, _, _ = select.select(fds, [], [], 0.005)
        if sys.stdin in ready:
            line = sys.stdin.readline()
            if not line or line.strip() == "quit":
                break
        if port not in ready:
            continue
        for m in mav.parse_buffer(port.read()) or []:
            if m.get_srcSystem() != 1 or m.get_srcComponent() != 197:
                continue
            kind = m.get_type()
            t = time.monotonic() - start
            s = seen.setdefault(kind, {"count": 0, "first_s": t, "last_s": t, "id": m.get_msgId()})
            s["count"] += 1
            s["last_s"] = t
            if kind in kept:
                d = m.to_dict()
                d["at_s"] = t
                kept[kind].append(d)
            if kind == "COMMAND_LONG":
                result = mavlink2.MAV_RESULT_ACCEPTED
                if m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                    if args.deny_arm:
                        result = mavlink2.MAV_RESULT_DENIED
                    else:
                        state["armed"] = m.param1 == 1.0
                elif m.command == mavlink2.MAV_CMD_DO_SET_MODE:
                    state["mode"] = int(m.param2)
                elif m.command == mavlink2.MAV_CMD_DO_GRIPPER:
                    state["grips"] += 1
                    if state["grips"] > args.deny_gripper_after:
                        result = mavlink2.MAV_RESULT_DENIED
                else:
                    result = mavlink2.MAV_RESULT_UNSUPPORTED
                mav.command_ack_send(m.command, result)
    report = {"seen": seen, "kept": kept, "state": state,
              "duration_s": time.monotonic() - start,
              "attitude": {"roll": ROLL, "pitch": PITCH, "yaw": YAW}}
    print("REPORT " + json.dumps(report), flush=True)


if __name__ == "__main__":
    main()
