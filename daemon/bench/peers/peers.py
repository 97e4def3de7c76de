"""The peers of `atid bench peers`: what a user would write or install instead of ATI, stage by stage.

A worker driven by the Rust harness over stdin/stdout, one JSON object per line:
  {"cmd": "setup", "stage": NAME, "args": {...}} -> {"ok": true, "iters": N, "check": ...}
  {"cmd": "run", "samples": S}                   -> {"ok": true, "ns_per_iter": [S floats]}
  {"cmd": "quit"}
Each sample times `iters` calls of the stage with time.perf_counter_ns (iters chosen at setup so that
a sample lasts about 2 ms). The harness runs ATI's samples and these in alternating rounds, so both
see the same machine. `check` returns the peer's output on the shared inputs, which the harness
compares with ATI's: a peer that computes something else is reported, not timed blindly.

`serve-decide --port P` instead serves ati.v1.Decision/Decide with grpcio and the same L1/L2 rule.

The ports are written to be fast in their language: plain floats and `bisect` for the scalar rule
(`a*b + a` on numpy float64 scalars took 157 ns against 49 ns on floats here, `python -m timeit`), whole-array numpy/OpenCV calls for frames, Pillow's C
resampler for the L3 input, onnxruntime's own session with the same thread count as ATI's.
"""
import argparse
import bisect
import json
import math
import random
import sys
import time
import tomllib
from pathlib import Path

SAMPLE_NS = 2_000_000


# ---------------------------------------------------------------- L1 + L2 (camera), a faithful port


class Map:
    """A piecewise map (linear, or linear in log-log), clamped at its end points."""

    def __init__(self, spec):
        pts = spec["points"]
        self.xs = [p[0] for p in pts]
        self.ys = [p[1] for p in pts]
        self.log = spec.get("interp") == "log_log"
        f = math.log if self.log else (lambda v: v)
        self.us = [f(x) for x in self.xs]
        self.vs = [f(y) for y in self.ys]
        self.slopes = [0.0] + [(self.vs[i] - self.vs[i - 1]) / (self.us[i] - self.us[i - 1]) for i in range(1, len(pts))]

    def __call__(self, x):
        xs = self.xs
        if x <= xs[0]:
            return self.ys[0]
        if x >= xs[-1]:
            return self.ys[-1]
        i = bisect.bisect_left(xs, x)
        if self.log:
            return math.exp(self.vs[i - 1] + self.slopes[i] * (math.log(x) - self.us[i - 1]))
        return self.ys[i - 1] + self.slopes[i] * (x - xs[i - 1])


class Grid:
    def __init__(self, values):
        self.v = values
        self.last = len(values) - 1

    def ceil(self, x):  # smallest index whose value >= x (the last if none)
        return min(bisect.bisect_left(self.v, x), self.last)

    def floor(self, x):  # largest index whose value <= x (0 if none)
        return max(bisect.bisect_right(self.v, x) - 1, 0)

    def nearest(self, x):
        i = self.ceil(x)
        if i == 0:
            return 0
        lo, hi = self.v[i - 1], self.v[i]
        return i - 1 if x - lo <= hi - x else i


class CameraRule:
    """sim-camera.toml's L1 (the §4.2 reflex and the envelope) and L2 (contexts, arms, ε-greedy)."""

    def __init__(self, toml_path, epsilon=0.3, decay=100.0, min_epsilon=0.02, seed=1):
        d = tomllib.loads(Path(toml_path).read_text())
        self.exp = Grid(d["knobs"]["exposure"]["grid"]["values"])
        self.iso = Grid(d["knobs"]["iso"]["grid"]["values"])
        r = d["reflex"]
        self.exp_def = r["exp_def_s"]
        self.t_acc, self.t_gyro, self.iso_def = Map(r["t_safe_acc"]), Map(r["t_safe_gyro"]), Map(r["iso_def"])
        self.t_lux = Map(d["bounds"]["exposure"]["min"])
        self.iso_cap = Map(d["bounds"]["iso"]["max"])
        cal = d["calibration"]
        offs = cal["arms"]["offsets"]
        assert cal["arms"]["knobs"] == ["iso", "exposure"]
        # Arm a: iso offset offs[a // n], exposure offset offs[a % n] (ATI's order).
        self.arms = [(offs[a // len(offs)], offs[a % len(offs)]) for a in range(len(offs) ** 2)]
        self.zero = self.arms.index((0, 0))
        motion, light = cal["dims"]
        self.acc_edges, self.gyro_edges = motion["edges"]
        self.lux_edges = light["edges"][0]
        self.light_bins = len(self.lux_edges) + 1
        self.contexts = (len(self.acc_edges) + 1) * self.light_bins
        self.eps0, self.decay, self.min_eps = epsilon, decay, min_epsilon
        n = len(self.arms)
        self.pulls = [[0] * n for _ in range(self.contexts)]
        self.sums = [[0.0] * n for _ in range(self.contexts)]
        self.greedy = [self.zero] * self.contexts
        self.eps = [self.epsilon_after(0)] * self.contexts
        self.learn = True
        self.rng = random.Random(seed)

    def epsilon_after(self, n):
        e = self.eps0 / (1.0 + n / self.decay) if self.decay > 0 else self.eps0
        return min(max(e, self.min_eps), 1.0)

    def update(self, c, a, reward):
        self.pulls[c][a] += 1
        self.sums[c][a] += reward
        p, s = self.pulls[c], self.sums[c]
        best, bv = self.zero, -math.inf
        for i in range(len(p)):
            if p[i] and s[i] / p[i] > bv:
                best, bv = i, s[i] / p[i]
        self.greedy[c] = best
        self.eps[c] = self.epsilon_after(sum(p))

    def decide(self, lux, acc, gyro):
        """-> (context, arm, propensity, exposure index, iso index, clamped, baseline indices)."""
        mb = max(bisect.bisect_right(self.acc_edges, acc), bisect.bisect_right(self.gyro_edges, gyro))
        c = mb * self.light_bins + bisect.bisect_right(self.lux_edges, lux)
        if self.learn:
            eps, g = self.eps[c], self.greedy[c]
            n = len(self.arms)
            if self.rng.random() < eps:
                arm = self.rng.randrange(n)
            else:
                arm = g
            prop = 1.0 - eps + eps / n if arm == g else eps / n
        else:
            arm, prop = self.zero, 1.0
        # L1's baseline: T = max(min(T_acc, T_gyro), T_lux); ISO = min(ISO_def·T_def/T, ISO_cap).
        t = max(min(self.t_acc(acc), self.t_gyro(gyro)), self.t_lux(lux))
        iso = min(self.iso_def(lux) * self.exp_def / t, self.iso_cap(lux))
        di, de = self.arms[arm]
        e0, i0 = self.exp.nearest(t), self.iso.nearest(iso)
        e, i = e0 + de, i0 + di
        # L1's envelope: the hardware grid, then Exp >= T_safe(lux) and ISO <= ISO_cap(lux).
        clamped = False
        if e < 0 or e > self.exp.last:
            e, clamped = min(max(e, 0), self.exp.last), True
        if i < 0 or i > self.iso.last:
            i, clamped = min(max(i, 0), self.iso.last), True
        lo = self.exp.ceil(self.t_lux(lux))
        if e < lo:
            e, clamped = lo, True
        hi = self.iso.floor(self.iso_cap(lux))
        if i > hi:
            i, clamped = hi, True
        return c, arm, prop, e, i, clamped, (e0, i0)


def stage_decision(a):
    rule = CameraRule(a["device"], seed=1)
    for c in range(rule.contexts):
        for arm in range(len(rule.arms)):
            rule.update(c, arm, arm / len(rule.arms))
    readings = [tuple(r) for r in a["readings"]]
    rule.learn = False
    check = [list(rule.decide(*r)[3:5]) for r in readings]
    rule.learn = True
    n = len(readings)
    state = [0]

    def step():
        k = state[0] = (state[0] + 1) % n
        return rule.decide(*readings[k])

    return step, check


# ---------------------------------------------------------------- frames: QV, L3 input, L3


def load_frame(a):
    import numpy as np

    raw = Path(a["frame"]).read_bytes()
    return np.frombuffer(raw, dtype=np.uint8).reshape(a["height"], a["width"], 3)


def qv_opencv():
    import cv2
    import numpy as np

    def qv(rgb):
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        lap = cv2.Laplacian(gray, cv2.CV_64F)
        _, sd = cv2.meanStdDev(lap)
        sat = cv2.countNonZero(cv2.inRange(gray, 250, 255)) / gray.size
        return float(sd[0, 0] ** 2), sat, float(cv2.mean(gray)[0])

    return qv, np


def stage_qv(a):
    rgb = load_frame(a)
    qv, _ = qv_opencv()
    return (lambda: qv(rgb)), list(qv(rgb))


def l3_parts(a):
    import numpy as np
    import onnxruntime as ort
    from PIL import Image

    so = ort.SessionOptions()
    so.intra_op_num_threads = a["threads"]
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(a["model"], so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x, y, side = a["view"]

    def preprocess(rgb):
        img = Image.fromarray(rgb, "RGB").resize((224, 224), Image.BILINEAR, box=(x, y, x + side, y + side))
        t = (np.asarray(img, dtype=np.float32) - 127.0) / 128.0
        return np.ascontiguousarray(t.transpose(2, 0, 1))[None]

    def infer(t):
        logits = sess.run(None, {name: t})[0][0]
        return int(np.argmax(logits))

    return preprocess, infer


def stage_l3(a):
    rgb = load_frame(a)
    preprocess, infer = l3_parts(a)
    return (lambda: infer(preprocess(rgb))), infer(preprocess(rgb))


def stage_preprocess(a):
    rgb = load_frame(a)
    preprocess, _ = l3_parts(a)
    return (lambda: preprocess(rgb)), float(preprocess(rgb).mean())


def stage_frame_loop(a):
    """The frame loop's steps in Python: readings -> L1/L2 -> QV -> L3 input -> L3."""
    rgb = load_frame(a)
    rule = CameraRule(a["device"], seed=1)
    rule.learn = False
    qv, _ = qv_opencv()
    preprocess, infer = l3_parts(a)
    lux, acc, gyro = a["reading"]

    def step():
        d = rule.decide(lux, acc, gyro)
        q = qv(rgb)
        return d, q, infer(preprocess(rgb))

    return step, step()[2]


# ---------------------------------------------------------------- audio


class Wiener:
    """ATI's suppressor in numpy: 20 ms sqrt-Hann analysis, 10 ms hop, decision-directed a-priori
    SNR, minimum-tracking noise floor, gain floor; then the digital gain."""

    LEVELS = [(0.0, 0.0), (1.0, -6.0), (1.5, -12.0), (2.0, -18.0), (3.0, -24.0)]

    def __init__(self, level, frame=160):
        import numpy as np

        self.np = np
        n = 2 * frame
        self.frame = frame
        self.window = np.sin(np.pi * (np.arange(n, dtype=np.float32) + 0.5) / n).astype(np.float32)
        bins = n // 2 + 1
        self.noise = np.zeros(bins, np.float32)
        self.smoothed = np.zeros(bins, np.float32)
        self.prev_clean = np.zeros(bins, np.float32)
        self.history = np.zeros(frame, np.float32)
        self.overlap = np.zeros(frame, np.float32)
        self.frames = 0
        self.over, floor_db = self.LEVELS[level]
        self.floor = np.float32(10 ** (floor_db / 20))
        self.level = level

    def process(self, x, gain_db):
        np = self.np
        x = x * np.float32(10 ** (gain_db / 20))
        buf = np.concatenate((self.history, x)) * self.window
        self.history = x
        spec = np.fft.rfft(buf)
        p = (spec.real * spec.real + spec.imag * spec.imag).astype(np.float32)
        first = self.frames < 10
        self.frames += 1
        if first:
            self.smoothed = p
            self.noise = np.maximum(p, 1e-12)
        else:
            self.smoothed = 0.8 * self.smoothed + 0.2 * p
            self.noise = np.where(self.smoothed < self.noise, np.maximum(self.smoothed, 1e-12), self.noise * 1.002)
        if self.level == 0:
            g = np.ones_like(p)
        else:
            nn = self.noise * self.over
            gamma = p / nn
            xi = 0.98 * self.prev_clean / nn + 0.02 * np.maximum(gamma - 1.0, 0.0)
            g = np.maximum(xi / (1.0 + xi), self.floor)
            self.prev_clean = g * g * p
        spec = spec * g
        y = np.fft.irfft(spec, n=2 * self.frame).astype(np.float32) * self.window
        out = self.overlap + y[: self.frame]
        self.overlap = y[self.frame :]
        return out


def stage_wiener(a):
    import numpy as np

    pcm = np.frombuffer(Path(a["pcm"]).read_bytes(), dtype="<i2").astype(np.float32) / 32768.0
    frames = [pcm[i : i + 160] for i in range(0, len(pcm) - 159, 160)]
    w = Wiener(a["level"])
    check = [w.process(f, a["gain_db"]) for f in frames]
    check = float(np.concatenate(check)[: a["check_samples"]].astype(np.float64).sum())
    w = Wiener(a["level"])
    state = [0]

    def step():
        k = state[0] = (state[0] + 1) % len(frames)
        return w.process(frames[k], a["gain_db"])

    return step, check


def stage_tf_microfrontend(a):
    """TensorFlow's compiled TFLM front end (the C library behind `audio_microfrontend`), with
    the micro_speech settings, as tests/python/tflm_reference.py runs it."""
    import numpy as np

    try:
        import tensorflow as tf
        from tensorflow.lite.experimental.microfrontend.python.ops import audio_microfrontend_op as fe
    except ImportError as e:
        raise RuntimeError(f"TensorFlow is not installed ({e.name})") from None
    # One thread, like ATI's front end: TensorFlow's own pools would otherwise take the core the
    # other side is timed on.
    try:
        tf.config.threading.set_intra_op_parallelism_threads(1)
        tf.config.threading.set_inter_op_parallelism_threads(1)
    except RuntimeError:
        pass  # already initialised in this worker
    audio = tf.constant(np.frombuffer(Path(a["pcm"]).read_bytes(), dtype="<i2"))

    def run():
        return fe.audio_microfrontend(
            audio, sample_rate=16000, window_size=30, window_step=20, num_channels=40,
            upper_band_limit=7500.0, lower_band_limit=125.0, smoothing_bits=10, even_smoothing=0.025,
            odd_smoothing=0.06, min_signal_remaining=0.05, enable_pcan=True, pcan_strength=0.95,
            pcan_offset=80.0, gain_bits=21, enable_log=True, scale_shift=6, left_context=0,
            right_context=0, frame_stride=1, zero_padding=False, out_scale=1, out_type=tf.uint16,
        )

    return run, [int(v) for v in run().numpy().reshape(-1)]


# ---------------------------------------------------------------- IMU


def stage_ahrs(a):
    import numpy as np
    from ahrs.filters import Madgwick

    f = Madgwick(gain=a["beta"], Dt=a["dt"])
    gyr, acc = np.array(a["gyro"], dtype=float), np.array(a["acc"], dtype=float)
    mag = np.array(a["mag"], dtype=float) if a.get("mag") else None
    q = np.array([1.0, 0.0, 0.0, 0.0])
    if mag is None:
        step_q = lambda q: f.updateIMU(q, gyr=gyr, acc=acc)
    else:
        step_q = lambda q: f.updateMARG(q, gyr=gyr, acc=acc, mag=mag)
    for _ in range(a["check_steps"]):
        q = step_q(q)
    state = [q]

    def step():
        state[0] = step_q(state[0])

    return step, [float(v) for v in q]


def stage_imufusion(a):
    import imufusion
    import numpy as np

    ahrs = imufusion.Ahrs()
    ahrs.set_sample_period(a["dt"])
    g = np.degrees(np.array(a["gyro"], dtype=float))
    acc = np.array(a["acc"], dtype=float) / 9.80665
    mag = np.array(a["mag"], dtype=float) if a.get("mag") else None
    if mag is None:
        step = lambda: ahrs.update_no_magnetometer(g, acc)
    else:
        step = lambda: ahrs.update(g, acc, mag)
    for _ in range(a["check_steps"]):
        step()
    return step, [float(v) for v in ahrs.get_quaternion()]


STAGES = {
    "l1_l2_decision": stage_decision,
    "qv": stage_qv,
    "l3_preprocess": stage_preprocess,
    "l3": stage_l3,
    "frame_loop": stage_frame_loop,
    "audio_gain_ns": stage_wiener,
    "tf_microfrontend": stage_tf_microfrontend,
    "imu_ahrs": stage_ahrs,
    "imu_imufusion": stage_imufusion,
}


def versions():
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for p in ["numpy", "opencv-python-headless", "pillow", "onnxruntime", "scipy", "ahrs", "imufusion", "grpcio", "mlserver", "tensorflow-cpu"]:
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return out


def calibrate(fn):
    for _ in range(3):  # warm-up: lazy initialisation, caches
        fn()
    n = 1
    while True:
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        dt = time.perf_counter_ns() - t0
        if dt >= SAMPLE_NS or n >= 1 << 24:
            return max(1, int(n * SAMPLE_NS / max(dt, 1)))
        n *= 4 if dt < SAMPLE_NS / 8 else 2


def worker():
    fn, iters = None, 1
    out = sys.stdout
    for line in sys.stdin:
        msg = json.loads(line)
        try:
            if msg["cmd"] == "quit":
                return
            if msg["cmd"] == "versions":
                reply = {"ok": True, "check": versions()}
            elif msg["cmd"] == "setup":
                fn, check = STAGES[msg["stage"]](msg["args"])
                iters = calibrate(fn)
                reply = {"ok": True, "iters": iters, "check": check}
            elif msg["cmd"] == "run":
                times = []
                for _ in range(msg["samples"]):
                    t0 = time.perf_counter_ns()
                    for _ in range(iters):
                        fn()
                    times.append((time.perf_counter_ns() - t0) / iters)
                reply = {"ok": True, "ns_per_iter": times}
            else:
                reply = {"ok": False, "error": f"unknown command {msg['cmd']!r}"}
        except Exception as e:  # the harness reports it beside the stage; the worker goes on
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        out.write(json.dumps(reply) + "\n")
        out.flush()


# ---------------------------------------------------------------- Decide over grpcio


def serve_decide(port, device, proto_root, threads):
    import importlib
    import tempfile
    from concurrent import futures

    import grpc
    import grpc_tools
    from grpc_tools import protoc

    stubs = Path(tempfile.mkdtemp(prefix="ati-peer-stubs-"))
    include = Path(grpc_tools.__file__).parent / "_proto"
    rc = protoc.main(["protoc", f"-I{proto_root}", f"-I{include}", f"--python_out={stubs}", f"--grpc_python_out={stubs}", "ati/v1/ati.proto"])
    if rc != 0:
        sys.exit(f"protoc failed with {rc}")
    sys.path.insert(0, str(stubs))
    pb = importlib.import_module("ati.v1.ati_pb2")
    rpc = importlib.import_module("ati.v1.ati_pb2_grpc")
    rule = CameraRule(device, seed=1)
    d = tomllib.loads(Path(device).read_text())
    ev, iv = d["knobs"]["exposure"]["grid"]["values"], d["knobs"]["iso"]["grid"]["values"]

    class Decision(rpc.DecisionServicer):
        def Decide(self, req, ctx):
            if req.modality != "camera":
                ctx.abort(grpc.StatusCode.NOT_FOUND, f"no modality {req.modality!r}")
            r = req.readings
            try:
                lux, acc, gyro = r["lux"], r["acc"], r["gyro"]
            except KeyError as e:
                ctx.abort(grpc.StatusCode.INVALID_ARGUMENT, f"readings.{e.args[0]}: missing")
            if not all(math.isfinite(v) for v in (lux, acc, gyro)):
                ctx.abort(grpc.StatusCode.INVALID_ARGUMENT, "readings: not finite")
            c, arm, prop, e, i, clamped, (e0, i0) = rule.decide(lux, acc, gyro)

            def setting(e, i):
                return pb.Setting(knobs=[pb.Knob(name="exposure", value=ev[e], index=e, unit="s"), pb.Knob(name="iso", value=iv[i], index=i, unit="iso")])

            return pb.DecideResponse(
                modality="camera", at_ns=time.monotonic_ns(), context=c, arm=arm, propensity=prop,
                baseline=setting(e0, i0), setting=setting(e, i), clamped=clamped,
            )

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=threads))
    rpc.add_DecisionServicer_to_server(Decision(), server)
    server.add_insecure_port(f"127.0.0.1:{port}")
    server.start()
    print("ready", flush=True)
    server.wait_for_termination()


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd")
    s = sub.add_parser("serve-decide")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--device", required=True)
    s.add_argument("--proto-root", required=True)
    s.add_argument("--threads", type=int, default=8)
    a = ap.parse_args()
    if a.cmd == "serve-decide":
        serve_decide(a.port, a.device, a.proto_root, a.threads)
    else:
        worker()


if __name__ == "__main__":
    main()
