"""Plant FMU runtime: a delay differential equation with an internal delay buffer.

This file is a TEMPLATE.  :mod:`plant_fmus.build` fills in ``BUILD_CONFIG``
(sizes, names, parameter start values, sector region) and the plant's kernel
(``plant_constants``, ``plant_rhs``, ``plant_output``, ``plant_nonlinearity``,
see :mod:`plant_fmus.definition`) at the marker below, and renames the class.
The result is one self-contained script importing only ``math`` and pythonfmu.

Numerics
--------
* Classical RK4 with a fixed internal step: a communication step ``H`` is cut
  into ``ceil(H / internal_step)`` equal sub-steps.
* History: every accepted point ``t_k`` is stored with ``x_k`` and the left and
  right derivatives ``x'(t_k-)``, ``x'(t_k+)`` (they differ where a held input
  jumps, at communication points).  Delayed values ``x(t - tau(t))`` are cubic
  Hermite interpolants (third order, matching RK4's dense output); before
  ``t0`` the initial function ``x0 + x0_slope (s - t0)`` is used exactly, so the
  derivative jump at ``t0`` is never smeared.  When ``tau(t)`` is shorter than
  the sub-step (the paper's tau vanishes at t = 3 pi/2 + 2 k pi), the point is
  past the newest sample; it is extrapolated with ``x'(t_n+)`` and the last
  interval's curvature.
* Breaking points: the history's derivative jump at ``t0`` propagates to
  ``xi_1 - tau(xi_1) = t0``, ``xi_2 - tau(xi_2) = xi_1``, ``xi_3``; sub-steps
  are cut there so that RK4 never steps across a kink of the right-hand side
  of low order.  (Kinks caused by input jumps at communication points are of
  order two and smaller; they are not tracked.)
* The buffer is a preallocated list of slots covering the maximal delay
  ``tau0 + |tau1|``; old slots are recycled, it grows only if the steps shrink.

FMI behaviour
-------------
* Faults (a non-finite input, a negative or non-finite step, a doStep before
  initialisation or at the wrong time, invalid parameters, a non-finite state)
  are logged with status Error and doStep returns fmi2Discard (pythonfmu 0.7.0
  maps ``False`` to Discard and any Python exception to Fatal, so raising is
  never used).  The instance stays usable.
* The sector region (the box bounds and the sector inequality
  ``0 <= phi_k xi_k <= h_k xi_k^2`` at the state) is watched at communication
  points, at most once per ``internal_step`` of simulated time.  Leaving it is
  logged ONCE with status Warning and the simulation continues; a state that
  starts outside (the paper's zero history has x2 = 0 < 0.1) is said once too.
* Speed: scalar Python floats only (no numpy dispatch), work lists and history
  slots preallocated, vector statements unrolled at build time, the common
  Hermite lookup inlined, get/set through one flat list indexed by value
  reference instead of pythonfmu's per-variable getters.
* ``_get_fmu_state``/``_set_fmu_state`` save and restore everything, the delay
  history included, as JSON-serialisable data; after a restore the FMU
  continues bit-for-bit.  Bytes that are not a saved state, or another FMU's
  state, are logged with status Error (never Fatal) and doStep is refused
  until a state of this plant is restored.
* The FMI 2.0 states (instantiated, initialization mode, step mode,
  terminated) are followed as by the controller and the sources: a call in
  the wrong state (exitInitializationMode without enterInitializationMode,
  entering twice, setupExperiment after it) is logged with status Error and
  ignored, and the next doStep returns fmi2Discard once; doStep before
  initialisation or after terminate is fmi2Discard.
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

BUILD_CONFIG = {}

# @@PLANT_KERNEL@@


#: What a plant kernel may raise on a bad state or parameter; caught, logged, never propagated
#: (a Python exception in a pythonfmu callback is fmi2Fatal and corrupts the instance).
_KERNEL_ERRORS = (ArithmeticError, ValueError, TypeError, KeyError, IndexError)
#: Largest memory the delay history may take: a history of ``2 tau_max / internal_step`` slots beyond
#: it is refused (parameters tau0, tau1, internal_step; the message states the bound).
_MAX_HISTORY_BYTES = 256 * 1024 * 1024


#: The key of the marker _fmu_state_from_bytes returns for bytes that are not a saved state.
_CORRUPT = "__corrupt_state__"


def _slot_bytes(n):
    """Bytes of one history slot: its time and three Python lists of n floats (x, f-, f+)."""
    return 32 + 3 * (56 + 32 * n)


#: FMI 2.0 co-simulation phases (the same numbering as the controller and the sources).
_INSTANTIATED, _INIT, _STEP, _TERMINATED = range(4)
_PHASE_NAMES = ("instantiated", "initialization mode", "step mode", "terminated")


def _finite(values):
    # fast path: one sum (a NaN or an infinity makes it non-finite); exact check only then
    if math.isfinite(sum(values)):
        return True
    return all(math.isfinite(v) for v in values)


class PlantSlave(Fmi2Slave):
    """Delayed plant FMU (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = BUILD_CONFIG
        self.description = cfg["description"]
        self.author = "hinf-cosim"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=cfg["stop_time"],
                                                    step_size=cfg["step_size"])
        n, m, s, l = cfg["n"], cfg["m"], cfg["s"], cfg["l"]
        self._n, self._m, self._s, self._l, self._L = n, m, s, l, cfg["L"]
        self._par = {}
        for name, start, _lower, _upper, _strict in cfg["parameters"]:
            self._par[name] = float(start)
        self._u = [0.0] * m
        self._w = [0.0] * s
        self._x = [0.0] * n
        self._y = [0.0] * l
        self._t = 0.0
        self._t0 = 0.0
        self._initialized = False
        self._phase = _INSTANTIATED
        self._order = ""  # an out-of-order call: logged, ignored, and the next doStep is discarded once
        self._fault = ""
        self._warned = False        # "left the region" given (watching stops)
        self._warned_start = False  # "starts outside the region" given
        self._seen_inside = False
        self._next_check = -math.inf
        # work lists (no allocation in the step)
        self._xd = [0.0] * n
        self._xs = [0.0] * n
        self._k1 = [0.0] * n
        self._work = (self._xd, self._xs, self._k1, [0.0] * n, [0.0] * n, [0.0] * n)  # xd, xs, k1..k4
        self._taup = (0.0, 0.0, 0.0)
        self._ready = False  # initialised and no fault: the fast path of do_step may run
        self._next_bp = math.inf
        self._h_int = 0.0
        self._xi = [0.0] * self._L
        self._phi = [0.0] * self._L
        self._k1_valid = False
        self._xd_time = None
        self._bt = []
        self._bx = []
        self._bfl = []
        self._bfr = []
        self._start = 0
        self._end = 0
        self._cur = 0
        self._bps = []
        self._bp = 0
        self._c = ()
        self._set_initial_state()

        self._par_vr = {}
        for name, _start, _lower, _upper, _strict in cfg["parameters"]:
            self._par_vr[name] = len(self.vars)
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                start=self._par[name],
                getter=(lambda k=name: self._par[k]), setter=(lambda v, k=name: self._set_parameter(k, v)),
            ))
        for i in range(m):
            self.register_variable(Real(
                "u[%d]" % (i + 1), causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                start=0.0, getter=(lambda i=i: self._u[i]), setter=(lambda v, i=i: self._u.__setitem__(i, v)),
            ))
        for i in range(s):
            self.register_variable(Real(
                "w[%d]" % (i + 1), causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                start=0.0, getter=(lambda i=i: self._w[i]), setter=(lambda v, i=i: self._w.__setitem__(i, v)),
            ))
        for i in range(n):
            self.register_variable(Real(
                "x[%d]" % (i + 1), causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                getter=(lambda i=i: self._x[i]),
            ))
        for i in range(l):
            self.register_variable(Real(
                "y[%d]" % (i + 1), causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                getter=(lambda i=i: self._y[i]),
            ))
        # Fast get/set: every Real by value reference in one flat list (the registered getters and
        # setters above serve pythonfmu's model description; get_real/set_real below bypass them).
        nvar = len(self.vars)
        self._io = [0.0] * nvar
        self._set_target = [None] * nvar  # vr -> (list, index) for inputs, name for parameters
        for vr, var in self.vars.items():
            name = var.name
            if name in self._par:
                self._set_target[vr] = name
            elif name.startswith("u["):
                self._set_target[vr] = (self._u, int(name[2:-1]) - 1)
            elif name.startswith("w["):
                self._set_target[vr] = (self._w, int(name[2:-1]) - 1)
            self._io[vr] = float(var.getter())
        names = [v.name for v in self.vars.values()]
        self._xo = names.index("x[1]")
        self._yo = names.index("y[1]") if l else nvar
        self._bad_input = False

    def _sync_outputs(self):
        io = self._io
        io[self._xo:self._xo + self._n] = self._x
        io[self._yo:self._yo + self._l] = self._y

    def get_real(self, vrs):
        io = self._io
        try:
            return [io[vr] for vr in vrs]
        except (IndexError, TypeError):
            self.log("getReal: unknown value reference in %r (valid: 0..%d)" % (list(vrs), len(io) - 1),
                     Fmi2Status.error)
            return [math.nan if not (isinstance(vr, int) and 0 <= vr < len(io)) else io[vr] for vr in vrs]

    def set_real(self, vrs, values):
        io = self._io
        targets = self._set_target
        for vr, v in zip(vrs, values):
            try:
                target = targets[vr]
            except (IndexError, TypeError):
                self.log("setReal: unknown value reference %r (valid: 0..%d); ignored" % (vr, len(io) - 1),
                         Fmi2Status.error)
                continue
            if target.__class__ is tuple:
                lst, i = target
                lst[i] = v
                io[vr] = v
                if not math.isfinite(v):
                    self._bad_input = True
            elif target is None:
                self.log("setReal: %s is an output and cannot be set; ignored" % self.vars[vr].name, Fmi2Status.error)
            else:
                self._set_parameter(target, v)

    # ------------------------------------------------------------------ set-up
    def _set_parameter(self, name, value):
        if self._initialized:
            self.log("parameter %s is fixed: it cannot be changed after initialisation (kept %r, ignored %r)"
                     % (name, self._par[name], value), Fmi2Status.error)
            return
        self._par[name] = float(value)
        self._io[self._par_vr[name]] = float(value)
        if name.startswith("x0["):
            self._set_initial_state()

    def _set_initial_state(self):
        """x(t0) = x0 and y from it (so outputs are right during initialisation)."""
        self._x = [self._par["x0[%d]" % (i + 1)] for i in range(self._n)]
        try:
            c = plant_constants({k: self._par[k] for k in BUILD_CONFIG["physical"]})
            plant_output(self._x, c, self._y)
        except _KERNEL_ERRORS:
            pass  # invalid parameters: reported at exitInitializationMode
        if hasattr(self, "_io"):
            self._sync_outputs()

    def _check_parameters(self):
        """Empty string if every parameter is valid, else what is wrong."""
        p = self._par
        for name, _start, lower, upper, strict in BUILD_CONFIG["parameters"]:
            v = p[name]
            if not math.isfinite(v):
                return "parameter %s: expected a finite number, got %r" % (name, v)
            if lower is not None and (v <= lower if strict else v < lower):
                return "parameter %s: expected a value %s %r, got %r" % (name, ">" if strict else ">=", lower, v)
            if upper is not None and v > upper:
                return "parameter %s: expected a value <= %r, got %r" % (name, upper, v)
        if p["tau0"] < abs(p["tau1"]):
            return ("parameters tau0, tau1: expected tau0 >= |tau1| so that tau(t) >= 0, got tau0=%r, tau1=%r"
                    % (p["tau0"], p["tau1"]))
        return ""

    def _out_of_order(self, msg):
        """Log a call made in the wrong phase; it is ignored and the next doStep returns fmi2Discard."""
        self._order = msg + "; call ignored"
        self._ready = False
        self.log(self._order, Fmi2Status.error)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._phase != _INSTANTIATED:
            return self._out_of_order("fmi2SetupExperiment called in %s; expected right after instantiation"
                                      % _PHASE_NAMES[self._phase])
        if not math.isfinite(start_time):
            self._fault = "setupExperiment: expected a finite start time, got %r" % start_time
            self.log(self._fault, Fmi2Status.error)
            return
        self._t0 = float(start_time)
        self._t = self._t0

    def enter_initialization_mode(self):
        if self._phase != _INSTANTIATED:
            return self._out_of_order("fmi2EnterInitializationMode called in %s; expected the instantiated state"
                                      % _PHASE_NAMES[self._phase])
        self._phase = _INIT

    def exit_initialization_mode(self):
        if self._phase != _INIT:
            return self._out_of_order("fmi2ExitInitializationMode called in %s; expected initialization mode"
                                      % _PHASE_NAMES[self._phase])
        self._phase = _STEP
        self._initialize()

    def terminate(self):
        self._phase = _TERMINATED
        self._ready = False

    def _initialize(self):
        problem = self._fault or self._check_parameters()
        if not problem:
            try:
                self._c = tuple(plant_constants({k: self._par[k] for k in BUILD_CONFIG["physical"]}))
            except _KERNEL_ERRORS as exc:
                problem = "plant constants could not be computed from the parameters: %s" % exc
        if problem:
            self._fault = problem
            self.log(problem + "; doStep will fail", Fmi2Status.error)
            self._initialized = True
            return
        n = self._n
        p = self._par
        self._tau0, self._tau1, self._omega = p["tau0"], p["tau1"], p["omega"]
        self._dmax = self._tau0 + abs(self._tau1)
        self._h_int = p["internal_step"]
        self._x0 = [p["x0[%d]" % (i + 1)] for i in range(n)]
        self._slope = [p["x0_slope[%d]" % (i + 1)] for i in range(n)]
        self._t = self._t0
        self._set_initial_state()
        cap = 2 * math.ceil(self._dmax / self._h_int) + 16
        if cap * _slot_bytes(n) > _MAX_HISTORY_BYTES:
            most = (_MAX_HISTORY_BYTES // _slot_bytes(n) - 16) // 2 * self._h_int
            self._fault = ("parameters tau0, tau1, internal_step: the delay history would need %d slots, "
                           "about %d MiB (tau0 + |tau1| = %r, internal_step = %r); expected at most %d MiB, "
                           "i.e. tau0 + |tau1| <= %.6g at this internal_step"
                           % (cap, cap * _slot_bytes(n) >> 20, self._dmax, self._h_int,
                              _MAX_HISTORY_BYTES >> 20, most))
            self.log(self._fault + "; doStep will fail", Fmi2Status.error)
            self._initialized = True
            return
        self._bt = [0.0] * cap
        self._bx = [[0.0] * n for _ in range(cap)]
        self._bfl = [[0.0] * n for _ in range(cap)]
        self._bfr = [[0.0] * n for _ in range(cap)]
        self._bt[0] = self._t0
        self._bx[0][:] = self._x
        self._x = self._bx[0]  # the state list is always the newest history slot
        self._bfl[0][:] = self._slope  # x'(t0-) is the initial function's slope
        self._start, self._end, self._cur = 0, 1, 0
        self._k1_valid = False
        self._xd_time = None
        self._bps = self._breaking_points(3)
        self._bp = 0
        self._next_bp = self._bps[0] if self._bps else math.inf
        self._taup = (self._tau0, self._tau1, self._omega)
        self._initialized = True
        self._ready = not self._order  # a pending out-of-order call is reported by the next doStep

    def _tau(self, t):
        return self._tau0 + self._tau1 * math.sin(self._omega * t)

    def _breaking_points(self, order):
        """xi_k with xi_k - tau(xi_k) = xi_{k-1}, xi_0 = t0 (fixed point; converges for mu < 1)."""
        pts = []
        prev = self._t0
        mu = abs(self._tau1 * self._omega)
        if self._dmax == 0.0 or mu >= 1.0:
            return pts
        for _ in range(order):
            xi = prev + self._tau(prev)
            for _it in range(200):
                nxt = prev + self._tau(xi)
                if abs(nxt - xi) <= 1e-15 * max(1.0, abs(xi)):
                    xi = nxt
                    break
                xi = nxt
            if xi - prev <= 1e-12:
                break
            pts.append(xi)
            prev = xi
        return pts

    # ------------------------------------------------------------------ buffer
    def _delayed(self, s, out):
        """out = x(s); True if interpolated or exact, False if extrapolated past the newest sample.

        Lines marked ``@vec`` are expanded per state component at build time.
        """
        if s <= self._t0:
            ds = s - self._t0
            x0 = self._x0
            sl = self._slope
            out[_i] = x0[_i] + sl[_i] * ds  # @vec
            return True
        bt = self._bt
        last = self._end - 1
        if s >= bt[last]:
            xb = self._bx[last]
            ds = s - bt[last]
            if ds == 0.0:
                out[_i] = xb[_i]  # @vec
                return True
            fb = self._bfr[last]
            if last > self._start:
                ka = last - 1
                dt = bt[last] - bt[ka]
                xa = self._bx[ka]
                fa = self._bfr[ka]
                fbl = self._bfl[last]
                c2 = 0.5 * ds * ds / (dt * dt)
                out[_i] = xb[_i] + ds * fb[_i] + c2 * (6.0 * (xa[_i] - xb[_i]) + dt * (2.0 * fa[_i] + 4.0 * fbl[_i]))  # @vec
            else:
                out[_i] = xb[_i] + ds * fb[_i]  # @vec
            return False
        k = self._cur
        if k >= last:
            k = last - 1
        while bt[k + 1] <= s:
            k += 1
        start = self._start
        while k > start and bt[k] > s:
            k -= 1
        self._cur = k
        ta = bt[k]
        dt = bt[k + 1] - ta
        th = (s - ta) / dt
        th2 = th * th
        th3 = th2 * th
        h00 = 2.0 * th3 - 3.0 * th2 + 1.0
        h01 = 1.0 - h00
        h10 = (th3 - 2.0 * th2 + th) * dt
        h11 = (th3 - th2) * dt
        xa = self._bx[k]
        fa = self._bfr[k]
        xb = self._bx[k + 1]
        fb = self._bfl[k + 1]
        out[_i] = h00 * xa[_i] + h10 * fa[_i] + h01 * xb[_i] + h11 * fb[_i]  # @vec
        return True

    def _new_slot(self, t_new):
        """Index of the slot for a new newest point at t_new (recycles old slots, grows if needed)."""
        end = self._end
        if end == len(self._bt):
            bt = self._bt
            horizon = t_new - self._dmax
            j = self._start
            # keep the last point at or before the horizon: it bounds the interval holding t - d
            while j + 1 < end and bt[j + 1] <= horizon:
                j += 1
            keep = end - j
            cap = len(bt)
            if j == 0 or keep > cap // 2:
                grow = cap
                n = self._n
                bt.extend([0.0] * grow)
                self._bx.extend([[0.0] * n for _ in range(grow)])
                self._bfl.extend([[0.0] * n for _ in range(grow)])
                self._bfr.extend([[0.0] * n for _ in range(grow)])
            if j > 0:
                self._bt = bt[j:end] + bt[:j] + bt[end:]
                self._bx = self._bx[j:end] + self._bx[:j] + self._bx[end:]
                self._bfl = self._bfl[j:end] + self._bfl[:j] + self._bfl[end:]
                self._bfr = self._bfr[j:end] + self._bfr[:j] + self._bfr[end:]
                self._start = 0
                self._end = end = keep
                self._cur = max(0, self._cur - j)
        self._bt[end] = t_new
        self._end = end + 1
        return end

    # ------------------------------------------------------------------ integration
    def _rk4(self, t, h):
        """One RK4 step from t to t + h with the held inputs; appends the new point to the history."""
        rhs = plant_rhs
        c = self._c
        u = self._u
        w = self._w
        x = self._x
        xd, xs, k1, k2, k3, k4 = self._work
        tau0, tau1, om = self._taup
        if not self._k1_valid:
            xt = self._xd_time  # xd still holds x(t - tau(t)) from the previous step's last stage?
            if xt is None or abs(xt - t) > 1e-12 * (1.0 + abs(t)):
                self._delayed(t - (tau0 + tau1 * math.sin(om * t)), xd)
            rhs(t, x, xd, u, w, c, k1)
        end = self._end
        bt = self._bt
        bx = self._bx
        bfl = self._bfl
        bfr = self._bfr
        fr = bfr[end - 1]
        fr[_i] = k1[_i]  # @vec
        th = t + 0.5 * h
        te = t + h
        t0 = self._t0
        tlast = bt[end - 1]
        # x(th - tau(th)): the common case (inside the stored history) inlined, the rest in _delayed
        sd = th - (tau0 + tau1 * math.sin(om * th))
        k = self._cur
        if t0 < sd < tlast and bt[k] <= sd:
            while bt[k + 1] <= sd:
                k += 1
            self._cur = k
            ta = bt[k]
            dt = bt[k + 1] - ta
            q = (sd - ta) / dt
            q2 = q * q
            q3 = q2 * q
            h00 = 2.0 * q3 - 3.0 * q2 + 1.0
            h01 = 1.0 - h00
            h10 = (q3 - 2.0 * q2 + q) * dt
            h11 = (q3 - q2) * dt
            xa = bx[k]
            fa = bfr[k]
            xb = bx[k + 1]
            fb = bfl[k + 1]
            xd[_i] = h00 * xa[_i] + h10 * fa[_i] + h01 * xb[_i] + h11 * fb[_i]  # @vec
        else:
            self._delayed(sd, xd)
        hh = 0.5 * h
        xs[_i] = x[_i] + hh * k1[_i]  # @vec
        rhs(th, xs, xd, u, w, c, k2)
        xs[_i] = x[_i] + hh * k2[_i]  # @vec
        rhs(th, xs, xd, u, w, c, k3)
        sd = te - (tau0 + tau1 * math.sin(om * te))
        k = self._cur
        if t0 < sd < tlast and bt[k] <= sd:
            while bt[k + 1] <= sd:
                k += 1
            self._cur = k
            ta = bt[k]
            dt = bt[k + 1] - ta
            q = (sd - ta) / dt
            q2 = q * q
            q3 = q2 * q
            h00 = 2.0 * q3 - 3.0 * q2 + 1.0
            h01 = 1.0 - h00
            h10 = (q3 - 2.0 * q2 + q) * dt
            h11 = (q3 - q2) * dt
            xa = bx[k]
            fa = bfr[k]
            xb = bx[k + 1]
            fb = bfl[k + 1]
            xd[_i] = h00 * xa[_i] + h10 * fa[_i] + h01 * xb[_i] + h11 * fb[_i]  # @vec
            exact = True
        else:
            exact = self._delayed(sd, xd)
        xs[_i] = x[_i] + h * k3[_i]  # @vec
        rhs(te, xs, xd, u, w, c, k4)
        if end < len(bt):
            bt[end] = te
            self._end = end + 1
            slot = end
            xn = bx[end]
            fl = bfl[end]
        else:
            slot = self._new_slot(te)  # may recycle or grow the lists
            xn = self._bx[slot]
            fl = self._bfl[slot]
        h6 = h / 6.0
        xn[_i] = x[_i] + h6 * (k1[_i] + 2.0 * (k2[_i] + k3[_i]) + k4[_i])  # @vec
        # the state list IS the newest history slot (never modified in place afterwards)
        self._x = xn
        # x'(te-) with this step's inputs; it is also the next sub-step's k1 (same inputs)
        rhs(te, xn, xd, u, w, c, k1)
        fl[_i] = k1[_i]  # @vec
        self._k1_valid = True
        self._xd_time = te if exact else None

    def do_step(self, current_time, step_size):
        t = self._t
        # fast path: initialised, no fault, finite inputs, consecutive time, one sub-step, no breaking point
        if (self._ready and 0.0 < step_size <= self._h_int and abs(current_time - t) <= 1e-9 * (1.0 + abs(t))
                and not self._bad_input and current_time + step_size <= self._next_bp):
            self._k1_valid = False  # the inputs may have changed: k1 is recomputed with them
            try:
                self._rk4(current_time, step_size)
            except _KERNEL_ERRORS as exc:
                return self._rhs_failed(current_time, exc)
            t_end = current_time + step_size
            self._t = t_end
            x = self._x
            if not math.isfinite(sum(x)):
                return self._finish_step(t_end)  # reports the non-finite state
            y = self._y
            plant_output(x, self._c, y)
            io = self._io
            io[self._xo:self._xo + self._n] = x
            io[self._yo:self._yo + self._l] = y
            if not self._warned and t_end >= self._next_check:
                self._check_region(t_end)
            return True
        return self._do_step_general(current_time, step_size)

    def _rhs_failed(self, t, exc):
        self._fault = "the right-hand side failed at t = %r, x = %r: %s" % (t, list(self._x), exc)
        self._ready = False
        self.log(self._fault, Fmi2Status.error)
        return False

    def _finish_step(self, t_end):
        self._t = t_end
        x = self._x
        if not _finite(x):
            self._fault = "the state became non-finite at t = %r: x = %r" % (t_end, list(x))
            self._ready = False
            self.log(self._fault, Fmi2Status.error)
            return False
        y = self._y
        plant_output(x, self._c, y)
        io = self._io
        io[self._xo:self._xo + self._n] = x
        io[self._yo:self._yo + self._l] = y
        if not self._warned and t_end >= self._next_check:
            self._check_region(t_end)
        return True

    def _do_step_general(self, current_time, step_size):
        if self._order:
            msg, self._order = self._order, ""
            self._ready = self._initialized and not self._fault and self._phase == _STEP
            self.log("doStep refused after an out-of-order call: " + msg, Fmi2Status.error)
            return False
        if self._phase != _STEP:
            when = "after terminate" if self._phase == _TERMINATED else "before exitInitializationMode"
            self.log("doStep called in %s (%s); expected step mode" % (_PHASE_NAMES[self._phase], when),
                     Fmi2Status.error)
            return False
        if self._fault:
            self.log("doStep refused: " + self._fault, Fmi2Status.error)
            return False
        if not self._initialized:
            self.log("doStep called before exitInitializationMode", Fmi2Status.error)
            return False
        if not (math.isfinite(step_size) and step_size >= 0.0):
            self.log("doStep: expected a finite communication step >= 0, got %r" % step_size, Fmi2Status.error)
            return False
        t = self._t
        if not math.isfinite(current_time) or abs(current_time - t) > 1e-9 * (1.0 + abs(t)):
            self.log("doStep at t = %r, but the plant is at t = %r (steps must follow each other)"
                     % (current_time, t), Fmi2Status.error)
            return False
        if self._bad_input:
            u = self._u
            w = self._w
            if not (_finite(u) and _finite(w)):
                self.log("doStep at t = %r: expected finite inputs, got u = %r, w = %r (step not taken)"
                         % (t, list(u), list(w)), Fmi2Status.error)
                return False
            self._bad_input = False
        if step_size == 0.0:
            return True
        t = current_time
        t_end = current_time + step_size
        # inputs are held over the step: the first k1 uses the new inputs
        self._k1_valid = False
        nsub = math.ceil(step_size / self._h_int - 1e-9)
        if nsub < 1:
            nsub = 1
        hs = step_size / nsub
        bps = self._bps
        i = 0
        try:
            while i < nsub:
                t_next = t_end if i == nsub - 1 else current_time + (i + 1) * hs
                if self._bp < len(bps):
                    bp = bps[self._bp]
                    if bp <= t + 1e-12:
                        self._advance_bp()
                        continue
                    if bp < t_next - 1e-12:
                        self._rk4(t, bp - t)
                        t = bp
                        self._advance_bp()
                        continue
                self._rk4(t, t_next - t)
                t = t_next
                i += 1
        except _KERNEL_ERRORS as exc:
            return self._rhs_failed(t, exc)
        while self._bp < len(bps) and bps[self._bp] <= t_end + 1e-12:
            self._advance_bp()
        return self._finish_step(t_end)

    def _advance_bp(self):
        self._bp += 1
        self._next_bp = self._bps[self._bp] if self._bp < len(self._bps) else math.inf

    def _check_region(self, t):
        """Sector-region watch, at communication points, at most once per internal_step of time.

        Two warnings at most, each once: the state is outside the region from
        the start (the paper's zero history has x2 = 0 < 0.1), and the state
        left the region after having been inside (then watching stops).
        """
        self._next_check = t + self._h_int * (1.0 - 1e-9)
        try:
            why = self._region_violation(t)
        except _KERNEL_ERRORS as exc:
            self._warned = True
            self.log("t = %r: the sector region could not be checked (%s); not checked again" % (t, exc),
                     Fmi2Status.warning)
            return
        if not why:
            self._seen_inside = True
        elif self._seen_inside:
            self._warned = True
            self.log("t = %r: the state left the region where the design's sector bound holds (%s; region: %s). "
                     "The H-infinity guarantee does not apply there; the simulation continues. "
                     "This warning is given once." % (t, why, BUILD_CONFIG["region"]), Fmi2Status.warning)
        elif not self._warned_start:
            self._warned_start = True
            self.log("t = %r: the state starts outside the region where the design's sector bound holds "
                     "(%s; region: %s). The H-infinity guarantee does not apply until it enters; the simulation "
                     "continues. Given once; leaving the region after entering it is reported once more."
                     % (t, why, BUILD_CONFIG["region"]), Fmi2Status.warning)

    def _region_violation(self, t):
        """Empty string if the state is in the region (box and sector inequality), else why not."""
        x = self._x
        for i, bound in enumerate(BUILD_CONFIG["box"]):
            if bound is None:
                continue
            lo, hi = bound
            if (lo is not None and x[i] < lo) or (hi is not None and x[i] > hi):
                return "%s = %r outside [%r, %r]" % (BUILD_CONFIG["states"][i], x[i], lo, hi)
        xi = self._xi
        phi = self._phi
        plant_nonlinearity(t, x, self._xd, self._u, self._w, self._c, xi, phi)
        for k, h in enumerate(BUILD_CONFIG["h"]):
            q = phi[k] * xi[k]
            if q < 0.0 or q > h * xi[k] * xi[k]:
                return "sector condition 0 <= phi/xi <= %r violated: xi[%d] = %r, phi[%d] = %r" % (
                    h, k + 1, xi[k], k + 1, phi[k])
        return ""

    # ------------------------------------------------------------------ state
    def _get_fmu_state(self):
        a, b = self._start, self._end
        return {
            "par": dict(self._par), "u": list(self._u), "w": list(self._w), "x": list(self._x), "y": list(self._y),
            "t": self._t, "t0": self._t0, "initialized": self._initialized, "fault": self._fault,
            "phase": self._phase, "order": self._order,
            "warned": self._warned, "warned_start": self._warned_start, "seen_inside": self._seen_inside,
            "next_check": self._next_check, "k1": list(self._k1), "k1_valid": self._k1_valid, "xd": list(self._xd),
            "xd_time": self._xd_time, "bt": self._bt[a:b], "bx": [list(v) for v in self._bx[a:b]],
            "bfl": [list(v) for v in self._bfl[a:b]], "bfr": [list(v) for v in self._bfr[a:b]],
            "cur": self._cur - a, "bps": list(self._bps), "bp": self._bp, "cap": len(self._bt),
        }

    @staticmethod
    def _fmu_state_from_bytes(state):
        # Called by fmi2DeSerializeFMUstate: a Python exception here would be fmi2Fatal, so bytes that are not
        # a state's JSON become a marker that _set_fmu_state refuses with an error (and doStep discards).
        try:
            return Fmi2Slave._fmu_state_from_bytes(state)  # pythonfmu's own reader (JSON)
        except (ValueError, TypeError, AttributeError, RecursionError) as exc:
            return {_CORRUPT: "%s: %s" % (type(exc).__name__, exc)}

    def _set_fmu_state(self, state):
        try:
            if not isinstance(state, dict) or _CORRUPT in state:
                raise ValueError(state.get(_CORRUPT) if isinstance(state, dict) else "not a mapping")
            self._restore(state)
        except (*_KERNEL_ERRORS, AttributeError, RecursionError) as exc:
            self._fault = "setFMUstate: not a state of this plant FMU (%s: %s)" % (type(exc).__name__, exc)
            self._ready = False
            self.log(self._fault, Fmi2Status.error)

    def _restore(self, state):
        n = self._n
        self._par = dict(state["par"])
        self._u[:] = state["u"]
        self._w[:] = state["w"]
        self._x = list(state["x"])
        self._y[:] = state["y"]
        self._t0 = state["t0"]
        self._initialized = False  # re-derive every constant from the restored parameters
        self._fault = ""
        phase = state.get("phase", _STEP if state["initialized"] else _INSTANTIATED)
        if phase not in (_INSTANTIATED, _INIT, _STEP, _TERMINATED):
            raise ValueError("phase %r" % (phase,))
        if state["initialized"]:
            self._initialize()
        self._phase = phase
        self._order = str(state.get("order", ""))
        self._t = state["t"]
        self._x = list(state["x"])
        self._y[:] = state["y"]
        self._fault = state["fault"]
        self._warned = state["warned"]
        self._warned_start = state["warned_start"]
        self._seen_inside = state["seen_inside"]
        self._next_check = state["next_check"]
        self._k1[:] = state["k1"]
        self._k1_valid = state["k1_valid"]
        self._xd[:] = state["xd"]
        self._xd_time = state["xd_time"]
        if state["initialized"]:
            count = len(state["bt"])
            cap = max(state["cap"], count + 1)
            self._bt = list(state["bt"]) + [0.0] * (cap - count)
            self._bx = [list(v) for v in state["bx"]] + [[0.0] * n for _ in range(cap - count)]
            self._bfl = [list(v) for v in state["bfl"]] + [[0.0] * n for _ in range(cap - count)]
            self._bfr = [list(v) for v in state["bfr"]] + [[0.0] * n for _ in range(cap - count)]
            self._start, self._end, self._cur = 0, count, state["cur"]
            self._x = self._bx[count - 1]
            self._bps = list(state["bps"])
            self._bp = state["bp"]
            self._next_bp = self._bps[self._bp] if self._bp < len(self._bps) else math.inf
        self._ready = self._initialized and not self._fault and not self._order and self._phase == _STEP
        self._rebuild_io()

    def _rebuild_io(self):
        io = self._io
        for vr, target in enumerate(self._set_target):
            if target.__class__ is tuple:
                io[vr] = target[0][target[1]]
            elif target is not None:
                io[vr] = self._par[target]
        self._sync_outputs()
        self._bad_input = not (_finite(self._u) and _finite(self._w))
