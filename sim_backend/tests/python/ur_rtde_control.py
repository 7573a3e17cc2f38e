"""Interop check: SDU's ur_rtde RTDEControlInterface / RTDEReceiveInterface / RTDEIOInterface against urcem-sim.

Usage: ur_rtde_control.py HOST SCENARIO [OUT_DIR]
Prints one `key value...` line per result (floats with repr); recordings go to OUT_DIR as CSV (ur_rtde's own file
recorder). The Rust test (sim_backend/tests/standin_ur_rtde.rs) starts urcem-sim and judges the output.

Scenarios:
  moves      moveJ, isSteady, moveL (TCP recorded), IO (digital out, speed slider), moveJ at half speed, stopScript
  servo      a 500 Hz servoJ loop (initPeriod/waitPeriod) for 2 s on a sinusoid, then servoStop
  speed      speedJ then speedStop (the test records the braking on the stand-in); async moveJ + stopJ;
             async moveL + stopL
  obstacle   moveJ into an obstacle -> protective stop; unlock via dashboard, reuploadScript, moveJ back;
             triggerProtectiveStop
  reconnect  disconnect / reconnect / moveJ; then an unsupported program through the secondary port
  extras     the upper register range, moveJ(path), forward/inverse kinematics, poseTrans, joint limits check
"""
import math
import os
import socket
import sys
import time

import dashboard_client
import rtde_control
import rtde_io
import rtde_receive

host, scenario = sys.argv[1], sys.argv[2]
out_dir = sys.argv[3] if len(sys.argv) > 3 else "."
out = {}


def emit():
    for key, val in out.items():
        if isinstance(val, (list, tuple)):
            print(key, " ".join(repr(float(v)) for v in val))
        else:
            print(key, repr(val) if not isinstance(val, str) else val)


def wait_until(cond, timeout):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if cond():
            return True
        time.sleep(0.002)
    return cond()


def try_unlock(d):
    """One unlock attempt through the dashboard (ur_rtde raises while the 5 s rule refuses it)."""
    d.closeSafetyPopup()
    try:
        d.unlockProtectiveStop()
    except RuntimeError:
        pass
    return d.safetystatus().endswith("NORMAL")


def connect():
    t0 = time.time()
    c = rtde_control.RTDEControlInterface(host)
    out["connect_s"] = time.time() - t0
    r = rtde_receive.RTDEReceiveInterface(host)
    return c, r


if scenario == "moves":
    c, r = connect()
    out["program_running"] = c.isProgramRunning()
    q0 = r.getActualQ()
    target = list(q0)
    target[0] += 0.25
    target[1] -= 0.1
    target[5] -= 0.3
    t0 = time.time()
    out["movej_ok"] = c.moveJ(target, 1.05, 1.4)
    out["movej_s"] = time.time() - t0
    out["movej_target"] = target
    out["movej_actual_q"] = r.getActualQ()
    out["steady"] = wait_until(c.isSteady, 2.0)
    # moveL: 8 cm across and 5 cm up, orientation kept; the TCP is recorded at 500 Hz.
    p0 = r.getActualTCPPose()
    p1 = list(p0)
    p1[0] += 0.08
    p1[2] += 0.05
    csv = os.path.join(out_dir, "movel.csv")
    r.startFileRecording(csv, ["timestamp", "actual_TCP_pose"])
    time.sleep(0.05)
    out["movel_ok"] = c.moveL(p1, 0.1, 0.5)
    wait_until(c.isSteady, 2.0)
    r.stopFileRecording()
    out["movel_csv"] = csv
    out["movel_start"] = p0
    out["movel_target"] = p1
    out["movel_actual"] = r.getActualTCPPose()
    # IO interface.
    io = rtde_io.RTDEIOInterface(host)
    out["set_do"] = io.setStandardDigitalOut(3, True)
    out["do3"] = wait_until(lambda: r.getDigitalOutState(3), 1.0)
    out["do2"] = r.getDigitalOutState(2)
    out["set_slider"] = io.setSpeedSlider(0.5)
    out["slider_seen"] = wait_until(lambda: abs(r.getSpeedScaling() - 0.5) < 1e-9, 1.0)
    out["speed_scaling"] = r.getSpeedScaling()
    # The same joint move at full and at half speed (slider 0.5 slows the profile in time).
    io.setSpeedSlider(1.0)
    wait_until(lambda: abs(r.getSpeedScaling() - 1.0) < 1e-9, 1.0)
    c.moveJ(q0, 1.05, 1.4)
    t0 = time.time()
    out["movej_full_ok"] = c.moveJ(target, 1.05, 1.4)
    out["movej_full_s"] = time.time() - t0
    io.setSpeedSlider(0.5)
    wait_until(lambda: abs(r.getSpeedScaling() - 0.5) < 1e-9, 1.0)
    t0 = time.time()
    out["movej_half_ok"] = c.moveJ(q0, 1.05, 1.4)
    out["movej_half_s"] = time.time() - t0
    io.setSpeedSlider(1.0)
    io.disconnect()
    c.stopScript()
    out["running_after_stop"] = not wait_until(lambda: not c.isProgramRunning(), 2.0)
    c.disconnect()
    r.disconnect()

elif scenario == "servo":
    c, r = connect()
    q0 = r.getActualQ()
    amp, freq, dt = 0.1, 0.5, 0.002
    # The ROS driver's servo parameters (lookahead 0.03 s, gain 2000); velocity/acceleration are unused by servoj.
    lookahead, gain = 0.03, 2000.0
    samples = []
    periods = []
    t_start = time.perf_counter()
    last = t_start
    n = 0
    while True:
        t_cycle = c.initPeriod()
        now = time.perf_counter()
        t = now - t_start
        if t > 2.0:
            break
        ref = list(q0)
        ref[0] = q0[0] + amp * math.sin(2 * math.pi * freq * t)
        ref[5] = q0[5] - amp * math.sin(2 * math.pi * freq * t)
        c.servoJ(ref, 0.5, 0.5, dt, lookahead, gain)
        q = r.getActualQ()
        samples.append((t, q[0], q[5]))
        periods.append(now - last)
        last = now
        n += 1
        c.waitPeriod(t_cycle)
    out["servo_iterations"] = n
    periods = sorted(periods[1:])
    out["servo_period_p50_ms"] = periods[len(periods) // 2] * 1e3
    out["servo_period_max_ms"] = periods[-1] * 1e3

    # Tracking: the delay d (0..60 ms) that best aligns the actual joint with the reference, and the error at it.
    def ref_at(t, sign):
        return sign * amp * math.sin(2 * math.pi * freq * t)

    # A sample counts where the client itself kept its 500 Hz over the last 60 ms: when this (shared, loaded)
    # machine stalls the Python loop, the reference the arm is given stalls too, and the arm rightly follows
    # what it was sent, not the ideal sinusoid. The share of such samples is reported and checked by the test.
    stall_s = 3 * dt
    stalls = [samples[i][0] for i in range(1, len(samples)) if samples[i][0] - samples[i - 1][0] > stall_s]

    def undisturbed(t):
        return not any(0.0 <= t - ts <= 0.06 for ts in stalls)

    steady = [(t, a0, a5) for (t, a0, a5) in samples if t > 0.2 and undisturbed(t)]
    out["servo_steady_share"] = len(steady) / max(1, sum(1 for s in samples if s[0] > 0.2))
    best = None
    for k in range(0, 61):
        d = k * 1e-3
        errs = [
            max(abs((a0 - q0[0]) - ref_at(t - d, 1)), abs((a5 - q0[5]) - ref_at(t - d, -1)))
            for (t, a0, a5) in steady
        ]
        rms = math.sqrt(sum(e * e for e in errs) / len(errs))
        if best is None or rms < best[1]:
            best = (d, rms, max(errs))
    out["servo_best_delay_ms"] = best[0] * 1e3
    out["servo_rms_at_delay"] = best[1]
    out["servo_max_at_delay"] = best[2]
    raw = [max(abs((a0 - q0[0]) - ref_at(t, 1)), abs((a5 - q0[5]) - ref_at(t, -1))) for (t, a0, a5) in steady]
    out["servo_max_error"] = max(raw)
    out["servo_stop_ok"] = c.servoStop(2.0)
    out["servo_steady"] = wait_until(c.isSteady, 3.0)
    c.stopScript()
    c.disconnect()
    r.disconnect()

elif scenario == "speed":
    c, r = connect()
    qd = [0.5, 0.0, 0.0, 0.0, 0.0, -0.4]
    out["speedj_ok"] = c.speedJ(qd, 0.8, 0.0)
    out["at_speed"] = wait_until(lambda: abs(r.getTargetQd()[0] - 0.5) < 1e-9, 2.0)
    time.sleep(0.1)
    # The braking is recorded by the test on the stand-in's side (every cycle it sends).
    t0 = time.time()
    out["speedstop_ok"] = c.speedStop(1.0)
    out["speedstop_s"] = time.time() - t0
    wait_until(c.isSteady, 2.0)
    out["qd_after_stop"] = r.getActualQd()
    # Async moveJ stopped half way with stopJ.
    q0 = r.getActualQ()
    far = list(q0)
    far[0] -= 1.0
    out["movej_async_ok"] = c.moveJ(far, 0.5, 1.0, True)
    # Stop it part way: once joint 0 has covered 0.3 of its 1 rad (however loaded the machine is).
    out["movej_under_way"] = wait_until(lambda: q0[0] - r.getActualQ()[0] > 0.3, 5.0)
    out["progress_running"] = c.getAsyncOperationProgress()
    out["stopj_ok"] = c.stopJ(2.0)
    wait_until(c.isSteady, 2.0)
    out["progress_after_stopj"] = c.getAsyncOperationProgress()
    out["stopj_q0_travel"] = q0[0] - r.getActualQ()[0]
    # Async moveL stopped with stopL.
    p0 = r.getActualTCPPose()
    p1 = list(p0)
    p1[1] -= 0.2
    out["movel_async_ok"] = c.moveL(p1, 0.1, 0.5, True)
    # Stop it part way: once the TCP has covered 6 cm of its 20.
    out["movel_under_way"] = wait_until(lambda: p0[1] - r.getActualTCPPose()[1] > 0.06, 5.0)
    out["stopl_ok"] = c.stopL(0.5)
    wait_until(c.isSteady, 2.0)
    out["stopl_travel"] = abs(r.getActualTCPPose()[1] - p0[1])
    c.stopScript()
    c.disconnect()
    r.disconnect()

elif scenario == "obstacle":
    c, r = connect()
    target = [float(x) for x in sys.argv[4].split(",")]
    back = r.getActualQ()
    out["movej_ok"] = c.moveJ(target, 1.0, 1.4)
    # moveJ returns on the control interface's own RTDE stream; the receive interface's thread reads another
    # stream and may see the stop a few cycles later.
    out["protective_stopped"] = wait_until(r.isProtectiveStopped, 1.0)
    out["safety_mode"] = r.getSafetyMode()
    out["program_running_in_stop"] = c.isProgramRunning()
    out["q_at_stop"] = r.getActualQ()
    d = dashboard_client.DashboardClient(host)
    d.connect()
    out["safetystatus"] = d.safetystatus()
    # urcem-sim started with a 1 s unlock delay for this test (UR: 5 s).
    wait_until(lambda: try_unlock(d), 5.0)
    out["safety_after_unlock"] = d.safetystatus()
    out["reupload_ok"] = c.reuploadScript()
    out["running_after_reupload"] = wait_until(c.isProgramRunning, 2.0)
    out["movej_back_ok"] = c.moveJ(back, 1.0, 1.4)
    out["back_error"] = max(abs(a - b) for a, b in zip(r.getActualQ(), back))
    # A protective stop the program asks for.
    out["trigger_ok"] = c.triggerProtectiveStop()
    out["triggered_stop"] = wait_until(r.isProtectiveStopped, 1.0)
    wait_until(lambda: try_unlock(d), 5.0)
    out["safety_after_second_unlock"] = d.safetystatus()
    d.disconnect()
    c.reuploadScript()
    wait_until(c.isProgramRunning, 2.0)
    c.stopScript()
    c.disconnect()
    r.disconnect()

elif scenario == "reconnect":
    c, r = connect()
    q0 = r.getActualQ()
    c.disconnect()
    out["connected_after_disconnect"] = c.isConnected()
    t0 = time.time()
    out["reconnect_ok"] = c.reconnect()
    out["reconnect_s"] = time.time() - t0
    out["connected_after_reconnect"] = c.isConnected()
    out["running_after_reconnect"] = c.isProgramRunning()
    target = list(q0)
    target[0] += 0.1
    out["movej_after_reconnect_ok"] = c.moveJ(target, 1.0, 1.4)
    out["movej_after_reconnect_error"] = max(abs(a - b) for a, b in zip(r.getActualQ(), target))
    c.stopScript()
    c.disconnect()
    # A second interface after the first is gone.
    c2 = rtde_control.RTDEControlInterface(host)
    out["second_movej_ok"] = c2.moveJ(q0, 1.0, 1.4)
    c2.stopScript()
    c2.disconnect()
    # A program urcem-sim does not run, through the secondary port.
    s = socket.create_connection((host, 30002), timeout=5)
    s.sendall(b"def my_gripper_prog():\n  textmsg(\"hello\")\n  set_digital_out(0, True)\nend\n")
    s.close()
    d = dashboard_client.DashboardClient(host)
    d.connect()
    wait_until(lambda: "my_gripper_prog" in d.programState(), 2.0)
    out["unknown_program_state"] = d.programState()
    out["unknown_running"] = d.running()
    out["unknown_runtime_state"] = r.getRuntimeState()
    out["unknown_program_bit"] = (r.getRobotStatus() >> 1) & 1
    d.disconnect()
    r.disconnect()

elif scenario == "extras":
    flags = rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT | rtde_control.RTDEControlInterface.FLAG_UPPER_RANGE_REGISTERS
    c = rtde_control.RTDEControlInterface(host, 500.0, flags)
    r = rtde_receive.RTDEReceiveInterface(host)
    out["upper_running"] = c.isProgramRunning()
    q0 = r.getActualQ()
    a = list(q0)
    a[0] += 0.15
    b = list(a)
    b[2] -= 0.1
    # moveJ(path): each entry is 6 joints + speed, acceleration, blend.
    out["path_ok"] = c.moveJ([a + [0.8, 1.2, 0.0], b + [0.8, 1.2, 0.0]])
    out["path_end_error"] = max(abs(x - y) for x, y in zip(r.getActualQ(), b))
    wait_until(c.isSteady, 2.0)
    out["fk"] = c.getForwardKinematics()
    out["tcp"] = r.getActualTCPPose()
    out["fk_of_q0"] = c.getForwardKinematics(q0)
    ik = c.getInverseKinematics(out["fk_of_q0"], q0)
    out["ik_error"] = max(abs(x - y) for x, y in zip(ik, q0))
    out["pose_trans"] = c.poseTrans([0.1, 0.0, 0.0, 0.0, 0.0, math.pi / 2], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    out["joints_ok"] = c.isJointsWithinSafetyLimits(q0)
    bad = list(q0)
    bad[2] = 3.5
    out["joints_bad"] = c.isJointsWithinSafetyLimits(bad)
    c.stopScript()
    c.disconnect()
    r.disconnect()

else:
    print("error unknown scenario", scenario)
    sys.exit(2)

emit()
