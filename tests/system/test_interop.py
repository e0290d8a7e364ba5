"""Real ground stations and SDKs against a real swarm: MAVSDK (its native binding), dronekit2 and MAVProxy,
installed as the test extra ``interop`` (``pip install -e '.[test,interop]'``; .ci/run installs it).

Each test starts `swarm-emu up` with the ground station's port of its own, runs the client in a process
of its own (each of them keeps threads and sockets a test must be able to end), and always tears both
down."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SCENARIOS
from tests.system.test_mavlink_up import events, free_udp_port, summary, wait_started

pytestmark = [pytest.mark.slow, pytest.mark.network]


class Swarm:
    """`swarm-emu up` seven.yaml in real time with its ground station on ``port``; ended on exit."""

    def __init__(self, tmp_path: Path, port: int, duration_s: float, *extra: str):
        self.out = tmp_path / "up"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "swarm_emu",
                "up",
                str(SCENARIOS / "seven.yaml"),
                "--gcs",
                f"udpout:127.0.0.1:{port}",
                "--duration-s",
                str(duration_s),
                "--out",
                str(self.out),
                "-q",
                "--no-plots",
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def __enter__(self) -> "Swarm":
        try:
            self.endpoints = wait_started(self.out)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _client(code: str, timeout_s: float) -> dict:
    """Run ``code`` (which prints one JSON line last) in a fresh interpreter; its answer."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout_s
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert proc.returncode == 0 and lines, (
        f"client failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    return json.loads(lines[-1])


def test_mavsdk_discovers_reads_sets_and_is_refused_missions_cleanly(tmp_path):
    port = free_udp_port()
    with Swarm(tmp_path, port, 40, "--gcs-control", "open"):
        got = _client(
            f"""
            import json, time
            from mavsdk import Mavsdk, Configuration, ComponentType
            from mavsdk.plugins.telemetry import Telemetry
            from mavsdk.plugins.param import Param
            from mavsdk.plugins.mission import Mission, MissionPlan, MissionItem, MissionError
            from mavsdk.plugins.failure import Failure, FailureUnit, FailureType

            m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            m.add_any_connection("udpin://127.0.0.1:{port}")
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and len([s for s in m.get_systems() if s.has_autopilot()]) < 7:
                time.sleep(0.2)
            systems = {{s.get_system_id(): s for s in m.get_systems() if s.has_autopilot()}}
            out = {{"systems": sorted(systems)}}
            s = systems[2]
            tel, par, mis, fail = Telemetry(s), Param(s), Mission(s), Failure(s)
            got = {{}}
            tel.subscribe_home(lambda h, u=None: got.setdefault("home", (h.latitude_deg, h.longitude_deg)))
            tel.subscribe_landed_state(lambda x, u=None: got.setdefault("landed", getattr(x, "name", str(x))))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 8 and not ("home" in got and "landed" in got):
                time.sleep(0.1)
            out["home"], out["landed"] = got.get("home"), got.get("landed")
            p = tel.position()
            out["position"] = (p.latitude_deg, p.longitude_deg)
            out["rate"] = str(tel.set_rate_position(10.0))
            out["sysid"] = par.get_param_int("SYSID_THISMAV")
            out["form_a"] = par.get_param_float("FORM_A")
            allp = par.get_all_params()
            out["n_params"] = len(allp.float_params) + len(allp.int_params)
            item = MissionItem(36.07, 120.38, 5.0, 1.0, True, float("nan"), float("nan"),
                               MissionItem.CameraAction.NONE, float("nan"), float("nan"), float("nan"),
                               float("nan"), float("nan"), MissionItem.VehicleAction.NONE)
            t0 = time.monotonic()
            try:
                mis.upload_mission(MissionPlan([item]))
                out["upload"] = "accepted"
            except MissionError as e:
                out["upload"] = str(e._result.result) if hasattr(e, "_result") else str(e)
            out["upload_s"] = time.monotonic() - t0
            try:
                mis.clear_mission()
                out["clear"] = "ok"
            except MissionError as e:
                out["clear"] = str(e)
            fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 0)
            fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0)
            out["failure"] = "ok"
            print(json.dumps(out))
            m.destroy()
            """,
            timeout_s=120,
        )
    assert got["systems"] == list(range(1, 8))
    assert got["home"] == pytest.approx((36.07, 120.38), abs=1e-6) and "IN_AIR" in got["landed"]
    assert got["position"][0] == pytest.approx(36.07, abs=0.01)
    assert got["sysid"] == 2 and got["form_a"] == 1.0 and got["n_params"] == 13
    assert got["upload"] != "accepted" and got["upload_s"] < 5, got  # refused, with a result: no time-out
    assert got["clear"] == "ok" and got["failure"] == "ok"
    ev = events(tmp_path / "up")
    kinds = [(e["event"], e.get("fault")) for e in ev if e.get("vehicle") == 2 and e["event"].startswith("fault_")]
    assert kinds == [("fault_injected", "thruster"), ("fault_cleared", "thruster")]


def test_dronekit_connects_and_is_ready(tmp_path):
    port = free_udp_port()
    with Swarm(tmp_path, port, 40):
        got = _client(
            f"""
            import json, time
            import dronekit
            t0 = time.monotonic()
            v = dronekit.connect("udpin:127.0.0.1:{port}", wait_ready=True, timeout=30, heartbeat_timeout=30)
            out = {{"ready_s": time.monotonic() - t0, "mode": v.mode.name, "armed": v.armed,
                   "gps_fix": v.gps_0.fix_type, "lat": v.location.global_frame.lat,
                   "heading": v.heading, "groundspeed": v.groundspeed}}
            v.close()
            print(json.dumps(out))
            """,
            timeout_s=120,
        )
    assert got["ready_s"] < 10, got
    assert got["mode"] == "GUIDED" and got["armed"] and got["gps_fix"] == 3
    assert got["lat"] == pytest.approx(36.07, abs=0.01) and got["heading"] is not None and got["groundspeed"] >= 0
    # (dronekit's home_location is ArduPilot's mission item 0; a vehicle with no mission has none: not asked here)


class MAVProxy:
    """MAVProxy under a pseudo-terminal, as a person runs it: type a command, read what it prints."""

    def __init__(self, port: int, cwd: Path):
        import pty

        exe = Path(sys.executable).parent / "mavproxy.py"
        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(exe),
                f"--master=udpin:127.0.0.1:{port}",
                "--mav20",
                "--default-modules=link,param,wp,mode,cmdlong,misc",
                "--state-basedir",
                str(cwd),
                "--logfile",
                str(cwd / "mav.tlog"),
            ],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=cwd,
            start_new_session=True,
        )
        os.close(slave)
        self.text = ""

    def type(self, line: str) -> None:
        os.write(self.master, (line + "\n").encode())

    def read(self, seconds: float) -> str:
        import select

        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.master], [], [], 0.1)
            if r:
                try:
                    self.text += os.read(self.master, 65536).decode(errors="replace")
                except OSError:
                    break
        return self.text

    def wait_for(self, needle: str, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if needle in self.read(0.2):
                return True
        return False

    def close(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait()
        os.close(self.master)


def test_mavproxy_sees_seven_without_loss_fetches_sets_and_is_answered_on_missions(tmp_path):
    import re

    assert (Path(sys.executable).parent / "mavproxy.py").exists(), "MAVProxy: pip install -e '.[test,interop]'"
    port = free_udp_port()
    with Swarm(tmp_path, port, 60, "--gcs-control", "open"):
        mp = MAVProxy(port, tmp_path)
        try:
            assert mp.wait_for("Detected vehicle", 20), mp.text[-2000:]
            mp.read(6.0)
            found = set(re.findall(r"Detected vehicle (\d+):1", mp.text))
            assert found == {str(i) for i in range(1, 8)}, found
            mp.type("vehicle 2")
            mp.read(1.0)
            t0 = time.monotonic()
            mp.type("param fetch")
            assert mp.wait_for("Received 13 parameters", 10), mp.text[-2000:]
            fetch_s = time.monotonic() - t0
            mp.type("param set LIM_SPEED_MPS 0.05")
            mp.read(2.0)
            mp.type("wp list")
            mp.read(2.0)
            mp.type("wp clear")
            mp.read(2.0)
            wp = tmp_path / "one.txt"
            wp.write_text(
                "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t36.07\t120.38\t0\t1\n"
                "1\t0\t3\t16\t0\t0\t0\t0\t36.0701\t120.3801\t5\t1\n"
            )
            mp.type(f"wp load {wp}")
            mp.read(4.0)
            mp.type("link")
            mp.read(3.0)
        finally:
            mp.close()
    text = mp.text
    (tmp_path / "mavproxy.txt").write_text(text)  # (the transcript, for whoever reads a failure)
    assert fetch_s < 3.0, f"param fetch took {fetch_s:.1f} s (an FTP time-out?)"
    losses = [float(x) for x in re.findall(r"(\d+(?:\.\d+)?)% loss", text)]
    assert losses and max(losses) < 5.0, losses
    assert "fence breach" not in text.lower() and "Arming checks disabled" not in text
    assert "GUIDED> Mode GUIDED" in text or "Mode GUIDED" in text  # (custom_mode 0 read as STABILIZE)
    assert "Requesting 0 waypoints" in text  # wp list
    assert "MISSION_ACK: TYPE_MISSION: ACCEPTED" in text  # wp clear
    assert "MISSION_ACK: TYPE_MISSION: UNSUPPORTED" in text  # wp load: refused cleanly, with why
    s = summary(tmp_path / "up")
    polls = {d["id"]: (d.get("ground") or {}).get("home_requests", 0) for d in s["vehicles_detail"]}
    assert max(polls.values()) <= 1, polls  # home was sent as its link came up: no polling for it
    ev = events(tmp_path / "up")
    (ps,) = [e for e in ev if e.get("event") == "param_set" and e.get("vehicle") == 2]
    assert ps["name"] == "LIM_SPEED_MPS" and ps["value"] == 0.05
    from swarm_emu.results.runfolder import read_trajectory

    t, ids, _, eta_dot = read_trajectory(tmp_path / "up" / "trajectory.csv")  # and it took effect there
    speed = np.linalg.norm(eta_dot[:, list(ids).index(2), :3], axis=1)
    k = int(np.searchsorted(t, ps["t"]))
    assert speed[k + 1 :].max() <= 0.05 + 1e-9 and speed[:k].max() > 0.05
    assert s["ground_station"]["links_up"] >= 7
