"""A step replayed as a graph (warpfib/replay.py, `Simulation.advance`): every step launches
what the step two before it launched and reads and allocates nothing; the device's step count,
impeller angle and flow-rate control give the host's numbers; replayed steps (CPU captures, and
CUDA graphs on the GPU machine) equal eager ones bit for bit.

The scenes: scenes/ci_tank.toml with flexible cylinders (contacts between them and with the
impeller, which turns through its ramp), the flexible settling cylinder of scenes/ci_settling.toml,
and the lattice alone in the periodic channel of scenes/ci_microchannel.toml at its flow rate.
"""

import ctypes
import inspect
import math
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpfib import contacts
from warpfib.flow import INTERVAL, RESPONSE_STEPS
from warpfib.impeller import angular_speed, turned
from warpfib.kernels import impeller as impeller_kernels
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def scene(name: str, *assignments) -> Scene:
    text = (SCENES / f"{name}.toml").read_text()
    for assignment in assignments:
        text = assign(text, assignment)
    return Scene.from_text(text, name=name)


def flexible_tank() -> Scene:
    """Four flexible cylinders touching each other and the impeller, which ramps up over 6 steps."""
    return scene("ci_tank", "particles.rigid=false", "groups.sigma=50", "impeller.ramp_steps=6", "output.interval=8")


def settling_fiber() -> Scene:
    return scene("ci_settling", "particles.rigid=false", "groups.sigma=5", "particles.segments=12")


CHANNEL = """
[domain]
size = [58, 5, 29]
faces = { x = "periodic", y = "wall", z = "wall" }
[fluid]
tau = 0.75
[flow]
superficial_velocity = 1.6667e-3
axis = "x"
[run]
steps = 1
"""


def channel() -> Scene:
    """The periodic channel of scenes/ci_microchannel.toml at its flow rate, without the fiber."""
    return Scene.from_text(CHANNEL, name="channel")


# --- what a step launches -------------------------------------------------------------------

LAUNCH = inspect.signature(wp.launch)


def describe(value):
    """A launch argument as a replayed graph holds it: arrays by their memory, structs field by
    field, everything else by value."""
    if isinstance(value, wp.array):
        return ("array", value.ptr, value.shape, value.strides, value.dtype)
    fields = getattr(getattr(value, "_cls", None), "vars", None)
    if fields is not None:  # a wp.struct instance
        return ("struct", value._cls.key, tuple((name, describe(getattr(value, name))) for name in fields))
    if isinstance(value, (list, tuple, ctypes.Array)):  # sequences, Warp vectors and matrices
        return tuple(describe(v) for v in value)
    return getattr(value, "value", value)  # Warp scalars by their number


@wp.kernel(enable_backward=False)
def impeller_turns(
    rate: wp.float64,
    ramp: int,
    steps: wp.array(dtype=int),
    angle: wp.array(dtype=wp.float64),
    speed: wp.array(dtype=wp.float64),
    turn: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    angle[i] = impeller_kernels.turned(rate, ramp, steps[i])
    speed[i] = impeller_kernels.angular_speed(rate, ramp, steps[i])
    turn[i] = impeller_kernels.turn(rate, ramp, steps[i])


class StepRecorder:
    """Per step: every launch (kernel, dim, block size, arguments), memset and copy on the
    device, and every host read (`numpy`, `list`, `assign`, a copy between devices) or
    allocation, with their call sites."""

    def __init__(self, monkeypatch, device):
        self.steps, self.reads, self.allocations = [], [], []
        for name in ("launch", "launch_tiled"):
            monkeypatch.setattr(wp, name, self._launch(getattr(wp, name)))
        for name in ("zero_", "fill_"):
            monkeypatch.setattr(wp.array, name, self._memset(name, getattr(wp.array, name)))
        monkeypatch.setattr(wp, "copy", self._copy(wp.copy))
        for name in ("numpy", "list", "assign"):
            monkeypatch.setattr(wp.array, name, self._read(name, getattr(wp.array, name)))
        d = wp.get_device(device)
        allocators = {d.get_allocator()} | ({d.get_allocator(pinned=True)} if d.is_cpu else set())
        for allocator in allocators:
            monkeypatch.setattr(allocator, "allocate", self._allocate(allocator.allocate))
        self._recording = False

    def record(self, step):
        self.steps.append([])
        self._recording = True
        try:
            step()
        finally:
            self._recording = False

    def _note(self, log, what):
        if self._recording:
            log.append(
                (what, [f"{f.filename.rsplit('/', 1)[-1]}:{f.lineno} {f.function}" for f in inspect.stack()[2:6]])
            )

    def _launch(self, original):
        def launch(*args, **kwargs):
            if self._recording:
                a = LAUNCH.bind(*args, **kwargs).arguments
                self.steps[-1].append(
                    (
                        a["kernel"].key,
                        describe(a["dim"]),
                        a.get("block_dim"),
                        tuple(describe(v) for v in a.get("inputs", ())),
                    )
                )
            return original(*args, **kwargs)

        return launch

    def _memset(self, name, original):
        def memset(array, *args):
            if self._recording:
                self.steps[-1].append((name, describe(array), describe(args)))
            return original(array, *args)

        return memset

    def _copy(self, original):
        def copy(dest, src, *args, **kwargs):
            if self._recording:
                if dest.device != src.device:
                    self._note(self.reads, "copy between devices")
                self.steps[-1].append(("copy", describe(dest), describe(src), describe(args), tuple(kwargs.items())))
            return original(dest, src, *args, **kwargs)

        return copy

    def _read(self, name, original):
        def read(array, *args, **kwargs):
            self._note(self.reads, name)
            return original(array, *args, **kwargs)

        return read

    def _allocate(self, original):
        def allocate(size):
            self._note(self.allocations, f"{size} B")
            return original(size)

        return allocate


@pytest.mark.parametrize("make", [flexible_tank, settling_fiber], ids=["tank", "settling_fiber"])
def test_every_step_launches_what_the_step_two_before_launched(make, monkeypatch):
    """Steps k and k + 2 (both buffer parities, through the impeller's ramp) launch the same
    kernels over the same sizes with the same arrays and the same scalars, memset and copy the
    same, and nothing in them reads the device back or allocates: what a captured pair of steps
    replays is what the eager steps would do."""
    sim = Simulation(make(), "cpu")
    sim.advance(1)  # the first step after set-up starts the internal-momentum difference
    recorder = StepRecorder(monkeypatch, "cpu")
    for _ in range(4):
        recorder.record(sim.step)
    monkeypatch.undo()
    assert recorder.reads == [] and recorder.allocations == []
    assert len(recorder.steps[0]) > 20  # the recorder saw the stages' launches
    for k in (0, 1):
        first, again = recorder.steps[k], recorder.steps[k + 2]
        assert len(first) == len(again)
        for a, b in zip(first, again):
            assert a == b, f"step {k + 1} and step {k + 3} differ at {a[0]}"


def test_the_recorder_sees_a_host_step_number_a_read_and_an_allocation(monkeypatch):
    """The recorder can fail: a step that reads the device's step back, allocates and launches
    with it as a scalar is reported, and differs from the step two on."""
    sim = Simulation(flexible_tank(), "cpu")
    sim.advance(1)
    place = sim.impeller.place

    def host_numbered():
        step = int(sim.clock.array.numpy()[0])
        out = [wp.zeros(1, dtype=t) for t in (wp.float64, wp.float64, wp.vec3)]
        wp.launch(impeller_turns, 1, [0.0, step, sim.clock.array, *out])
        place()

    monkeypatch.setattr(sim.impeller, "place", host_numbered)
    recorder = StepRecorder(monkeypatch, "cpu")
    for _ in range(3):
        recorder.record(sim.step)
    monkeypatch.undo()
    assert [what for what, _ in recorder.reads] == ["numpy"] * 3
    assert len(recorder.allocations) == 9
    assert recorder.steps[0] != recorder.steps[2] and len(recorder.steps[0]) == len(recorder.steps[2])


# --- the device's numbers against the host's ------------------------------------------------


@pytest.mark.parametrize("ramp", [0, 1, 300, 4000])
def test_device_impeller_angle_and_speed_are_the_hosts(device, ramp):
    """Through the ramp and 10^7 steps on: the device's float64 angle and speed are the host's
    (warpfib.impeller.turned, angular_speed) bit for bit; the float32 cosine, sine and speed the
    markers are turned with are the host's float64 values rounded to float32, on the CPU bit for
    bit, on a GPU within one float32 ulp (its float64 libm may differ from the host's in the last
    bit)."""
    s = scene("ci_tank_single", f"impeller.ramp_steps={ramp}").impeller
    steps = np.unique(np.concatenate([np.arange(0, 2 * ramp + 3), [4001, 123_457, 10_000_019]])).astype(np.int32)
    d = device
    out = (
        wp.zeros(len(steps), dtype=wp.float64, device=d),
        wp.zeros(len(steps), dtype=wp.float64, device=d),
        wp.zeros(len(steps), dtype=wp.vec3, device=d),
    )
    wp.launch(
        impeller_turns,
        len(steps),
        [2.0 * math.pi * s.revolutions_per_step, s.ramp_steps, wp.array(steps, dtype=int, device=d), *out],
        device=d,
    )
    angle, speed, turn = (a.numpy() for a in out)
    host_angle = np.array([turned(s.revolutions_per_step, s.ramp_steps, int(k)) for k in steps])
    host_speed = np.array([angular_speed(s.revolutions_per_step, s.ramp_steps, int(k)) for k in steps])
    np.testing.assert_array_equal(angle, host_angle)
    np.testing.assert_array_equal(speed, host_speed)
    wrapped = np.array([math.fmod(a, 2.0 * math.pi) for a in host_angle])
    host_turn = np.column_stack([np.cos(wrapped), np.sin(wrapped), host_speed]).astype(np.float32)
    ulps = 0 if wp.get_device(d).is_cpu else 1
    np.testing.assert_array_max_ulp(turn, host_turn, maxulp=ulps)
    assert np.abs(host_angle[-1]) > 1e4  # far beyond 2 pi: the wrapping is exercised


def test_device_flow_control_is_the_controllers_formula(device):
    """The body force the device sets every INTERVAL steps, and holds between, is
    F = D + (U* - U) / T, D = F_last - (U - U_last) / h (0 at the first update), evaluated here
    on the host from the momentum measured before each update step (the sums in another order:
    1e-9 relative)."""
    sim = Simulation(channel(), device)
    flow, target = sim.flow, sim.scene.flow.superficial_velocity
    expected, last = 0.0, None
    for step in range(3 * INTERVAL + 3):
        if step % INTERVAL == 0:
            u = flow.superficial_velocity()
            friction = 0.0 if last is None else expected - (u - last) / INTERVAL
            expected, last = friction + (target - u) / RESPONSE_STEPS, u
        held = flow.force
        sim.step()
        if step % INTERVAL:
            assert flow.force == held  # bit for bit between updates
        assert flow.force == pytest.approx(expected, rel=1e-9, abs=1e-9 * target / RESPONSE_STEPS)
        np.testing.assert_array_equal(sim.fluid.body_force.numpy()[0], np.float32([flow.force, 0.0, 0.0]))
    assert sim.clock.array.numpy()[0] == sim.steps
    assert flow.state()["flow/velocity"] == pytest.approx(last, rel=1e-12)


# --- replayed against eager -----------------------------------------------------------------


def replays(monkeypatch) -> list:
    """Counts the graph launches from here on."""
    launched = []
    launch = wp.capture_launch

    def counted(graph, *args, **kwargs):
        launched.append(graph)
        return launch(graph, *args, **kwargs)

    monkeypatch.setattr(wp, "capture_launch", counted)
    return launched


def assert_same(a: Simulation, b: Simulation):
    """Observables (the host reads of an output: torque records, contact diagnostics) and the
    whole state, bit for bit; the device's step count is the host's."""
    for one, other in ((a.observables(), b.observables()), (a.state(), b.state())):
        assert one.keys() == other.keys()
        for key, value in one.items():
            np.testing.assert_array_equal(np.asarray(other[key]), np.asarray(value), err_msg=key)
    assert int(a.clock.array.numpy()[0]) == int(b.clock.array.numpy()[0]) == a.steps == b.steps


def replay_against_eager(make, device, monkeypatch):
    """Eager steps against advance() with replay on, in chunks that start at both buffer
    parities and leave odd steps over, with outputs read between them, then both resumed from
    the eager run's state."""
    eager, graph = Simulation(make(), device), Simulation(make(), device)
    eager.replay.on, graph.replay.on = False, True
    launched = replays(monkeypatch)
    for chunk in (6, 5, 1, 4, 2):
        for _ in range(chunk):
            eager.step()
        graph.advance(chunk)
        assert_same(eager, graph)
    resumed = Simulation(make(), device)
    resumed.replay.on = True
    resumed.load_state(eager.steps, eager.state())
    eager.advance(5)
    resumed.advance(5)
    assert_same(eager, resumed)
    return launched


@pytest.mark.parametrize("make", [flexible_tank, channel], ids=["tank", "channel"])
def test_replayed_steps_equal_eager_steps_bit_for_bit(make, device, monkeypatch):
    """On the CPU Warp replays its own captures: the same path as CUDA graphs on a GPU."""
    launched = replay_against_eager(make, device, monkeypatch)
    assert len(launched) >= 8 and len(set(map(id, launched))) == 3  # two parities, and the resumed run's


def test_a_grown_partner_list_is_captured_anew(device, monkeypatch):
    """A search that needed more partner entries than the list holds (here the smallest list):
    the output read grows it, a new array, so the next pair of steps is captured anew; the
    replayed steps still equal the eager ones."""
    monkeypatch.setattr(contacts, "ENTRIES_PER_POINT", 0)  # 1024 entries, fewer than the tank needs
    eager, graph = Simulation(flexible_tank(), device), Simulation(flexible_tank(), device)
    eager.replay.on, graph.replay.on = False, True
    launched = replays(monkeypatch)
    eager.advance(5)
    graph.advance(5)
    captured = {id(g) for g in launched}
    assert_same(eager, graph)  # the read that grows the list
    assert graph.contacts.capacity > 1024
    eager.advance(4)
    graph.advance(4)  # from the buffer of a pair captured with the old list
    assert_same(eager, graph)
    assert len({id(g) for g in launched} - captured) == 1


def test_cuda_graph_replay_equals_eager_and_allocates_nothing(cuda_device, monkeypatch):
    """On CUDA replay is on by default; the replayed tank equals the eager steps bit for bit,
    and replaying allocates no device memory."""
    sim = Simulation(flexible_tank(), cuda_device)
    assert sim.replay.on
    replay_against_eager(flexible_tank, cuda_device, monkeypatch)
    sim.advance(3)  # captures
    wp.synchronize_device(cuda_device)
    before = wp.get_mempool_used_mem_current(cuda_device)
    sim.advance(20)
    wp.synchronize_device(cuda_device)
    assert wp.get_mempool_used_mem_current(cuda_device) == before
    assert sim.steps == int(sim.clock.array.numpy()[0]) == 23
