"""Real autopilots for the tests that fly them: stock ArduCopter SITL and stock PX4 SITL
(built outside this repository; the tests skip, saying why, without them), and the private
network namespace they run in.

- ``PLUMEFLEET_ARDUCOPTER``: ArduPilot's ``build/sitl/bin/arducopter`` (``./waf configure
  --board sitl`` then ``./waf copter``); its defaults,
  ``Tools/autotest/default_params/copter.parm``, are found in the tree the binary was built
  in, or under ``PLUMEFLEET_ARDUPILOT_DIR``.
- ``PLUMEFLEET_PX4``: PX4-Autopilot's ``build/px4_sitl_default`` (``make px4_sitl_default``),
  holding ``bin/px4`` and ``etc``.

Both listen on every interface (ArduCopter: TCP 5760/5762/5763 + 10 I, UDP 5501 + 10 I;
PX4: UDP 18570 + I, 14580 + I), so the vehicles, the GCS and any observer run in a private
user + network namespace (``unshare -rn``, joined with ``nsenter``) whose only link is its
loopback: nothing is reachable from outside it, and the default ports never clash with
another run.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mavclient import stop_process

from gcs.child_process import die_with_parent

ARDUCOPTER_ENV = "PLUMEFLEET_ARDUCOPTER"
ARDUPILOT_DIR_ENV = "PLUMEFLEET_ARDUPILOT_DIR"
PX4_ENV = "PLUMEFLEET_PX4"
DEFAULTS = Path("Tools/autotest/default_params/copter.parm")
ENTER = ["-U", "-n", "--preserve-credentials"]  # nsenter: the holder's user + net namespace


def arducopter_or_skip() -> tuple[Path, Path]:
    """(the arducopter binary, its copter.parm), or skip saying what is missing."""
    named = os.environ.get(ARDUCOPTER_ENV)
    if not named:
        pytest.skip(f"no ArduCopter SITL binary: set {ARDUCOPTER_ENV} to ArduPilot's "
                    "build/sitl/bin/arducopter")  # fmt: skip
    binary = Path(named).expanduser().resolve()
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        pytest.skip(f"{ARDUCOPTER_ENV}={named} is not an executable file")
    trees = [Path(d).expanduser() for d in [os.environ.get(ARDUPILOT_DIR_ENV)] if d]
    trees += binary.parents[:5]  # build/sitl/bin/arducopter sits 3 below the tree
    for tree in trees:
        if (tree / DEFAULTS).is_file():
            return binary, tree / DEFAULTS
    pytest.skip(f"no {DEFAULTS} beside {binary} (its ArduPilot tree) nor under "
                f"{ARDUPILOT_DIR_ENV}")  # fmt: skip


def namespace_or_skip() -> subprocess.Popen:
    """A process holding a new user + network namespace with its loopback up, or skip."""
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (util-linux / iproute2)")
    holder = subprocess.Popen(["unshare", "-rn", "sleep", "3600"], stderr=subprocess.PIPE,
                              preexec_fn=die_with_parent)  # fmt: skip
    for _ in range(500):  # unshare execs sleep once the namespaces and the uid map are made
        if holder.poll() is not None:
            reason = holder.stderr.read().decode(errors="replace").strip()
            pytest.skip(f"cannot make a user + network namespace here: {reason}")
        with contextlib.suppress(OSError):
            if Path(f"/proc/{holder.pid}/comm").read_text().strip() == "sleep":
                break
        time.sleep(0.02)
    up = subprocess.run(["nsenter", "-t", str(holder.pid), *ENTER, "ip", "link", "set", "lo",
                         "up"], capture_output=True, text=True)  # fmt: skip
    if up.returncode != 0:
        stop_process(holder)
        pytest.skip(f"cannot bring up the namespace's loopback: {up.stderr.strip()}")
    return holder


def in_namespace(holder: subprocess.Popen, cmd: list[str], log: Path, **kw) -> subprocess.Popen:
    """``cmd`` inside ``holder``'s namespace (nsenter execs it: the PID is the command's),
    stdout and stderr into ``log``; SIGTERM if the test process dies without cleaning up."""
    with log.open("w") as f:
        return subprocess.Popen(
            ["nsenter", "-t", str(holder.pid), *ENTER, *cmd],
            stdout=f, stderr=subprocess.STDOUT, preexec_fn=die_with_parent, **kw,
        )  # fmt: skip


def px4_or_skip() -> Path:
    """PX4's ``build/px4_sitl_default`` (holding bin/px4 and etc), or skip saying why."""
    named = os.environ.get(PX4_ENV)
    if not named:
        pytest.skip(f"no PX4 SITL build: set {PX4_ENV} to PX4-Autopilot's "
                    "build/px4_sitl_default (make px4_sitl_default)")  # fmt: skip
    build = Path(named).expanduser().resolve()
    if not (os.access(build / "bin" / "px4", os.X_OK) and (build / "etc").is_dir()):
        pytest.skip(f"{PX4_ENV}={named} holds no bin/px4 and etc")
    return build


def start_px4(holder: subprocess.Popen, build: Path, instance: int,
              home: tuple[float, float, float], where: Path) -> subprocess.Popen:  # fmt: skip
    """PX4 SITL instance ``instance`` (sysid instance + 1; its GCS link sends from UDP
    18570 + instance to 14550) with its built-in simulator SIH (airframe 10040,
    sihsim_quadx) at ``home`` (lat, lon, alt AMSL), in ``holder``'s namespace. It runs in
    ``where``/``instance`` with a /tmp of its own (PX4 keeps its lock file and daemon socket
    at /tmp/px4_lock-I, /tmp/px4-sock-I), so ``where`` must not lie under /tmp: PX4 resolves
    its working directory to an absolute path."""
    cwd = where / str(instance)
    private_tmp = where / f"tmp-{instance}"
    cwd.mkdir(parents=True)
    private_tmp.mkdir()
    lat, lon, alt = home
    env = {**os.environ, "PX4_SYS_AUTOSTART": "10040", "PX4_SIM_MODEL": "sihsim_quadx",
           "PX4_PARAM_SIH_LOC_LAT0": f"{lat:.7f}", "PX4_PARAM_SIH_LOC_LON0": f"{lon:.7f}",
           "PX4_PARAM_SIH_LOC_H0": f"{alt:.2f}",
           # no gyro_calibration: at arming its Run() re-arms its own periodic HRT call while
           # PX4's POSIX HRT thread is still in that call's callout; the call is then queued
           # twice and the queue loses every periodic call after it, SIH's baro, mag, GPS and
           # battery simulators among them (platforms/posix/src/px4/common/drv_hrt.cpp
           # hrt_call_invoke vs hrt_call_internal; docs/flying-real-autopilots.md)
           "PX4_PARAM_IMU_GYRO_CAL_EN": "0"}  # fmt: skip
    script = 'mount --bind "$1" /tmp && exec "$2" -i "$3" -d "$4"'
    return in_namespace(holder, [
        "unshare", "--mount", "--propagation", "private", "--", "/bin/sh", "-c", script, "sh",
        str(private_tmp), str(build / "bin" / "px4"), str(instance), str(build / "etc"),
    ], cwd / "px4.log", cwd=cwd, env=env, stdin=subprocess.DEVNULL)  # fmt: skip


def closest_pair(tracks: dict[int, np.ndarray]) -> tuple[float, tuple[int, int], float]:
    """(distance m, pair, wall s) of the closest approach of any two tracks, each
    interpolated (linearly, in wall time) at the other's samples where both exist."""
    best = (math.inf, (0, 0), 0.0)
    for a, b in itertools.combinations(sorted(tracks), 2):
        for p, q in ((tracks[a], tracks[b]), (tracks[b], tracks[a])):
            t = p[:, 0]
            inside = (t >= q[0, 0]) & (t <= q[-1, 0])
            if not inside.any():
                continue
            other = np.column_stack([np.interp(t[inside], q[:, 0], q[:, i]) for i in (1, 2, 3)])
            dist = np.linalg.norm(p[inside, 1:] - other, axis=1)
            i = int(np.argmin(dist))
            if dist[i] < best[0]:
                best = (float(dist[i]), (a, b), float(t[inside][i]))
    return best


_STANDBY_WATCH = """
import os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
want, end = set(map(int, sys.argv[2].split(","))), time.monotonic() + float(sys.argv[3])
link = mavutil.mavlink_connection(sys.argv[1], source_system=254)
while want and time.monotonic() < end:
    msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
    if msg is not None and msg.system_status == 3:  # MAV_STATE_STANDBY: preflight checks pass
        want.discard(msg.get_srcSystem())
sys.exit(1 if want else 0)
"""


def wait_for_px4_standby(holder: subprocess.Popen, sysids: list[int], log: Path,
                         timeout_s: float = 120.0) -> None:  # fmt: skip
    """Listen (never send: PX4 replies to whoever spoke first) on udpin 127.0.0.1:14550 in
    ``holder``'s namespace until every PX4 in ``sysids`` heart-beats MAV_STATE_STANDBY (its
    preflight checks pass, some 4 sim s after boot), as a pilot waits for a ready vehicle."""
    watch = in_namespace(holder, [sys.executable, "-c", _STANDBY_WATCH, "udpin:127.0.0.1:14550",
                                  ",".join(map(str, sysids)), str(timeout_s)], log)  # fmt: skip
    assert watch.wait(timeout=timeout_s + 30) == 0, log.read_text()[-2000:]
