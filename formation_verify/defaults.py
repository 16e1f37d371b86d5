"""Named tolerances and thresholds of formation-verify, in one place.

Every numeric tolerance or threshold that decides something (a grid test, a step
count, a size from which a different code path is taken) is named here with its
meaning and unit, so that it is tuned in one place and cited by name elsewhere.
Sections belong to the layers that use them.
"""
from __future__ import annotations

# -- numeric and simulation --
#: Relative tolerance of time-grid tests [1]: a time t lies on a grid of spacing u when
#: ``|k u - t| <= GRID_TOL * max(1, t)`` (switch times, output and sample grids, phase
#: boundaries, the tie-breaking of sample indices ``floor(t / ts + GRID_TOL)``).
GRID_TOL = 1e-9
#: Absolute tolerance [output steps] for a segment end of the adaptive run to count as an
#: output time (``|t / output_step - round(t / output_step)| < OUTPUT_GRID_TOL``).
OUTPUT_GRID_TOL = 1e-7
#: Robots up to which a closed loop is expanded into one SX graph before it is generated as
#: C (faster code, slower compilation above).
EXPAND_UP_TO = 30
#: Chains of more robots than this are folded (``mapaccum``) instead of composed per level.
FOLD_ABOVE = 8
#: Robots per expanded block of a folded chain.
CHAIN_BLOCK = 10
#: Output times per call of the compiled observation of an adaptive run (bounds its memory).
OBSERVE_CHUNK = 16
#: Threads that reconstruct the global states of an error-coordinate run (blocks of output times in parallel;
#: at most the machine's cores).
SIMULATION_THREADS = 2
#: Fewest robot poses (robots x output times) reconstructed in threads: below it one thread is faster (thread
#: start-up and hand-over cost more than they save; measured on 2 cores: 5-robot paper scenario 13.3 -> 5.4 ms
#: in one thread, chain of 20 15.5 -> 10.6 ms, 50 24.7 -> 19.8 ms, equal at 100 robots x 2401 times, and
#: threads faster from there: 300 robots 72 -> 60 ms, 1000 robots 211 -> 164 ms).
RECONSTRUCT_THREADED_MIN_POSES = 200_000
#: Blocks of :data:`RECONSTRUCT_WIDTH` output times per call when the reconstruction runs in one thread without a
#: C compiler (CasADi's evaluation; fewer calls from Python).  Compiled, one call takes a whole phase.
RECONSTRUCT_SERIAL_BLOCKS = 16
#: Chunks of output times per thread of a threaded compiled reconstruction (one call each; a thread slowed by
#: other load takes fewer of them).
RECONSTRUCT_CHUNKS_PER_THREAD = 4
#: Output times per call of the compiled reconstruction of global states from errors (error coordinates).
RECONSTRUCT_WIDTH = 32
#: Most integrator steps one scenario may ask for (``duration / step``).
MAX_FIXED_STEPS = 5e7
#: Most steps (accepted + rejected) of one call of the adaptive driver.
MAX_ADAPTIVE_STEPS = 10_000_000
#: Default step of the fixed-step methods [s] (``Scenario.step``).
FIXED_STEP = 0.05
#: Default largest step of the adaptive DOP853 [s], independent of the output spacing (the output times
#: are interpolated by the dense output); in error coordinates the steps grow up to the stability limit
#: of the converged error dynamics once the transient is over.
ADAPTIVE_MAX_STEP = 5.0
#: First trial step of the adaptive DOP853 [s] (at most the largest step; the controller adapts it at once).
ADAPTIVE_FIRST_STEP = 0.01
#: R0's own integration in error coordinates runs with rtol and atol divided by this (3 states: cheap, and
#: every reconstructed pose inherits R0's error).
REFERENCE_TOLERANCE_FACTOR = 100
#: Default local error tolerances of the adaptive DOP853 (relative, absolute [m, rad]).
ADAPTIVE_RTOL = 1e-8
ADAPTIVE_ATOL = 1e-10
#: The error estimate of an adaptive run repeats it with rtol and atol divided by this.
ADAPTIVE_ESTIMATE_FACTOR = 1000
#: Bytes a simulation may hold for its output (estimated before it starts; ``simulate --memory-budget`` and
#: ``simulate(..., memory_budget=...)`` change it); a run that would need more, or more than the machine's
#: available memory, is refused with exit 2 and the size it would need.
SIMULATION_MEMORY_BUDGET = 4 * 2**30
#: Deflate level of the trajectory npz written by ``simulate`` (1 = fastest; zlib's default 6 compresses the
#: float data little better and several times slower).
NPZ_COMPRESSION_LEVEL = 1
#: ``simulate`` draws no plots for more robots than this (one line per robot; a note says so).
PLOT_MAX_ROBOTS = 500
#: A robot is in formation when max(|e_x|, |e_y|, |e_th|) <= this [m, rad] (default).
FORMATION_TOLERANCE = 0.05
#: Steady-state errors are taken over the last this many seconds of each phase (default).
STEADY_WINDOW = 10.0

# -- certify --
# (the rounding grid 2**-GRID_BITS of certificate matrices is formation_verify.arith.GRID_BITS: arith is a leaf)
#: Relative back-off from the largest feasible LMI rate found, leaving an exact-check margin.
RATE_BACKOFF = 5e-4
#: Relative bisection tolerance of the constant and polytopic routes (a), (b).
BISECTION_TOL = 1e-3
#: Largest condition-number bound p_max / p_min accepted for a proposed P (keeps K finite).
P_CAP = 1e7
#: Solver statuses that count as a proposal (never "optimal_inaccurate").
SOLVER_OK = ("optimal",)
#: Grid sizes N tried by the periodic route (c), in order.
PERIODIC_GRIDS = (512, 2048, 8192)
#: Fractions of the Floquet rate tried by the periodic route (c), in order.
PERIODIC_FRACTIONS = (0.97, 0.94, 0.91, 0.85, 0.75, 0.6, 0.4, 0.2)
#: Over-rates g tried by route (c): P is generated for lam + g (floquet - lam), leaving a margin.
PERIODIC_OVERRATES = (0.2, 0.5)
#: Relative and absolute tolerances of the converse-Lyapunov integration of route (c) (float stage).
PERIODIC_RTOL, PERIODIC_ATOL = 1e-11, 1e-13
#: Relative integration tolerance of the numeric Floquet rate (bracketing only, never a proof).
FLOQUET_RTOL = 1e-10
#: Relative margin on the eigenvalue bounds p_min, p_max of a rounded P (p_min (1 - m), p_max (1 + m)).
EIGENVALUE_MARGIN = 1e-7
#: Decimal digits of the rational rates and p_min/p_max bounds written into a certificate.
RATE_DIGITS = 9
#: Envelope rate lambda = min(l1, l2, LAMBDA_FRACTION max(l1, l2)) (exact rational, Theorem 6.1 made explicit).
LAMBDA_FRACTION = (95, 100)
#: Envelope comparison system (certification/envelope.py): time steps of the grid on [0, T_end] [1].
ENVELOPE_STEPS = 256
#: Envelope horizon T_end = ENVELOPE_HORIZON / min_i l2_i [1]: beyond it the upstream heading transients
#: have decayed by e^-ENVELOPE_HORIZON and an analytic tail bound takes over.
ENVELOPE_HORIZON = 12
#: Candidate switch steps k0 (time k0 T_end / ENVELOPE_STEPS) from the non-expansive metric P0 to the
#: nominal certificate's metric; every candidate is sound, the smallest K is kept.
ENVELOPE_SWITCH_STEPS = (0, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96)
#: Above this many robots the envelope uses the coarser grid and fewer switch candidates below (the cost
#: is per robot; every choice is sound, only K grows a little).
ENVELOPE_FULL_UP_TO = 60
ENVELOPE_STEPS_LARGE = 64
ENVELOPE_SWITCH_STEPS_LARGE = (0, 2, 8)
#: Sub-intervals of each envelope step on which e^{F s} of a w-independent heading subsystem is enclosed [1].
HEADING_SUBSTEPS = 8
#: Certified separation (certification/separation.py): candidate radii rho (4/5)^k, k = 0..SEPARATION_RADII,
#: searched for the largest collision-free ball (bisection; every stated radius is verified directly).
SEPARATION_RADII = 48
#: Largest number of robots for which the separation is computed (it bounds every pair: O(n^2) pairs, each
#: summing tubes along the two paths); above it the certificate has no ``separation``.
SEPARATION_MAX_ROBOTS = 60
#: ``certify --separation-png``: simulations drawn (seeded, from the ball boundary) and seconds simulated after
#: the last switch of the schedule.
SEPARATION_PNG_RUNS = 4
SEPARATION_PNG_AFTER = 10.0
#: Relative slack when a saved certificate's float figures are compared with the recomputed ones.
RECHECK_SLACK = 1e-12
#: Robustness, method "impulse-l1" (constant w0; certification/robustness.py): the step D = 2^-p of the
#: impulse-response grid is the largest with ||A||_F D <= ROBUSTNESS_STEP_SCALE (the interpolation
#: remainder is about (||A||_F D)^2 / 12 of the bound) ...
ROBUSTNESS_STEP_SCALE = 1 / 8
#: ... the grid stops when the certified tail sqrt(kappa) |h_N| / l1 is below this fraction of int |h| / sqrt(m) ...
ROBUSTNESS_TAIL_FRACTION = 1e-3
#: ... or after this many steps (then the tail bound is simply larger) ...
ROBUSTNESS_MAX_STEPS = 20000
#: ... and the sup over output directions u uses the grid of side 2/g on the faces of [-1, 1]^m, g = this
#: (a power of 2; the covering factor is 1 / (1 - (m - 1) / (2 g^2)): 1.002 for m = 2, 1.008 for m = 3).
ROBUSTNESS_DIRECTION_GRID = 16
#: Working precision [bits] of the ball arithmetic of that grid (53 bits lose the recursion to wrapping).
ROBUSTNESS_PRECISION = 128
#: Route (d): fraction lambda' / lambda of the transition-matrix rate used for the converse P (exact).
PE_BOUND_FRACTION = (1, 2)
#: Route (d): decimal digits of the free proof parameters delta, a (rounded down to rationals).
PE_BOUND_PARAMETER_DIGITS = 6
#: Route (d): decimal digits of the rounded-outward constants (rate, p_min, p_max, lambda, k).
PE_BOUND_CONSTANT_DIGITS = 12
#: Route (d): grid sizes of the float search over delta (geometric) and a (linear in [0.02, 0.98]).
PE_BOUND_SEARCH = (48, 49)
#: Largest number of distinct frequencies handled by the torus bound of PE (11).
TRIG_MAX_FREQUENCIES = 3
#: Budget of box evaluations of the torus branch-and-bound of PE (11).
TORUS_BUDGET = 60000
#: Fractions of the grid estimate tried as the validated PE constant mu (torus bound), in order.
TORUS_MU_FRACTIONS = (0.95, 0.8, 0.5)
#: Fractions of the grid estimate tried for a point of the mu(T) curve (torus bound), in order.
MU_CURVE_FRACTIONS = (0.95, 0.8, 0.5, 0.2)
#: Horizon [s] of the necessity demonstration (the paper's "only if", simulated).
NECESSITY_T_END = 20.0
#: Output step [s] of the necessity demonstration.
NECESSITY_DT = 0.1
#: The demonstration "converges" when |e_1(t_end)| <= NECESSITY_CONVERGED |e_1(0)|.
NECESSITY_CONVERGED = 1e-3
#: Absolute and relative tolerances of the CVODES error simulation used by falsification.
FALSIFY_ABSTOL, FALSIFY_RELTOL = 1e-10, 1e-9
#: The falsification search built into certify (certification/falsify.py; issue 8 item 4): default budget [s]
#: of `certify --search` (0: off) ...
SEARCH_SECONDS = 4.0
#: ... skipped (with a note) above this many robots (the batched simulator is built per set-up) ...
SEARCH_MAX_ROBOTS = 25
#: ... RK4 step [s] of its batched simulations (checked against CVODES in tests/test_search.py) ...
SEARCH_STEP = 0.01
#: ... horizons: this many time constants 1/lambda of the slowest certified rate (transient ratios: the
#: ratio |e(t)| e^{lambda t} settles over the gap between lambda and the true rate) ...
SEARCH_TRANSIENT_RATES = 10.0
#: ... and of the slowest nominal rate (disturbance responses: the impulse response decays) ...
SEARCH_DISTURBANCE_RATES = 12.0
#: ... capped at [s] ...
SEARCH_MAX_HORIZON = 30.0
#: ... trajectories per batch, best starts kept per robot, share of the transient budget spent sampling ...
SEARCH_BATCH = 64
SEARCH_POOL = 4
SEARCH_SAMPLE_SHARE = 0.3
#: ... and the frequency grid [rad/s] of the sinusoidal and square-wave disturbances (beside the reference's).
SEARCH_FREQUENCIES = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
#: The search beside the sampled-data section (certification/falsify_sampled.py): RK4 steps per sample
#: interval of the simulated held pair loop (the hold makes each interval smooth: 50 steps of H/50 give
#: the one-period map to about 1e-10 at H = 0.36 s) and the amplitude of its central differences.
SAMPLED_SEARCH_SUBSTEPS = 50
SAMPLED_SEARCH_AMPLITUDE = 1e-5
#: ... at most this many sample intervals of its horizon (SEARCH_TRANSIENT_RATES / rate), and the relative
#: slack of its comparisons (far above the RK4 error, far below any certificate's margin: a violation is a bug).
SAMPLED_SEARCH_INTERVALS = 2000
SAMPLED_SEARCH_TOLERANCE = 1e-6

# -- certify: regions, gain tolerances, actuator limits, tuning (issue 13) --
#: Deepest halving of the branch and bound of region certificates over one gain (a box is at least 2**-depth
#: of the domain) ...
REGION_MAX_DEPTH = 8
#: ... and the halvings added per further gain (two gains: 12 in all, 6 per axis).
REGION_DEPTH_PER_AXIS = 4
#: Bisection steps on the rate of a box's common P when the rate just below the vertices' spectral bound fails.
REGION_BISECTION_STEPS = 6
#: A box whose sampled pointwise rates are all below this fraction of the target is dropped (search only) ...
REGION_DROP_FRACTION = 0.9
#: ... once it has been halved at least this many times per gain (large boxes are sampled too sparsely).
REGION_DROP_DEPTH = 3
#: Range [m, rad] of the bisection on log rho for the largest ball on which the actuator limits hold.
LIMITS_BALL_RANGE = (1e-9, 1e3)
#: Bisection steps on log rho of the largest ball (30 steps: relative resolution about 3e-8 over that range).
LIMITS_BISECTION_STEPS = 30
#: Random initial errors (on the sphere max_j |e_j(0)| = rho) simulated by the search for a limit violation.
LIMITS_SEARCH_SAMPLES = 8
#: Horizon [s] and output step [s] of each simulation of the limit-violation search.
LIMITS_SEARCH_T_END, LIMITS_SEARCH_DT = 5.0, 0.02
#: Significant digits of the tuned gains written to the config (exact rationals).
TUNE_DIGITS = 4
#: Range of every tuned gain [1] (the search stays inside it).
TUNE_GAIN_RANGE = (1e-2, 1e3)
#: Objective evaluations per start of the tuning search (an eighth of it when every evaluation certifies).
TUNE_MAX_EVALUATIONS = 400
#: Extra starts of the tuning search: the configured gains scaled by these factors.
TUNE_STARTS = (0.5, 2.0)

# -- certify: honest verdicts (issue 8) --
#: Largest transient constant K reported as a certified transient bound [1] (|e_i(t)| <= K e^{-lambda t}
#: |e_i(t0)|). A larger K (or one that overflows a float) says nothing a reviewer can use -- on a
#: ball of 1 m it bounds the error by more than 1000 km -- and is reported as "no useful transient
#: bound": the rate stays certified, no K is stated (never inf, never null).
TRANSIENT_K_MAX = 1e6

# -- input limits --
# Documented in README ("Input limits"); past a limit the input is refused with a one-line error naming
# the key (exit 2), past a work budget the claim or certificate is "inconclusive" with the reason (exit 1).
#: Largest TOML set-up file read [bytes] (checked before the file is parsed).
MAX_CONFIG_BYTES = 4_000_000
#: Largest certificate file read by ``check`` [bytes] (checked before the file is parsed).  A quasi-periodic
#: reference on the paper's dynamic set-up writes two torus certificates of about 50 000 3 x 3 rational nodes
#: each: 39 MB (measured); the 20 MB limit before refused what certify had written.
MAX_CERTIFICATE_BYTES = 100_000_000
#: Deepest nesting of tables and lists in a set-up file (the schema needs 5; checked after parsing,
#: and a file nested beyond the parser's own recursion limit is refused as such).
MAX_NESTING = 8
#: Longest list anywhere in a set-up file (one entry per robot at most: the robot limit).
MAX_LIST_LENGTH = 10_000
#: Largest number of robots.
MAX_ROBOTS = 10_000
#: Largest magnitude of an integer in a set-up file (a 64-bit signed integer: seeds, indices).
MAX_INTEGER = 2**63 - 1
#: Largest magnitude of any number in a set-up file, and of any constant (sub-)expression [1].
MAX_MAGNITUDE = 1e12
#: Nonzero numbers inside a reference expression (v0, w0) lie in [1/MAX_REFERENCE_NUMBER, MAX_REFERENCE_NUMBER]
#: in magnitude (frequencies, amplitudes, offsets of time: 1e300 t or 1e-300 t are refused).
MAX_REFERENCE_NUMBER = 1e6
#: Largest polynomial degree of a reference expression in t and its oscillations (Add: max, Mul: sum,
#: integer power: times the exponent), e.g. 3 + sin(t)**4 has degree 4; sympy's exact integrals and
#: periodicity tests grow steeply with it (measured: degree 5 takes 40 s in certify, 8 does not end).
MAX_REFERENCE_DEGREE = 4
#: Deepest nesting of function calls whose argument depends on t in a reference (sin(sin(sin(t))) is 3).
MAX_REFERENCE_CALL_NESTING = 4
#: Largest simulated duration [s].
MAX_DURATION = 1e7
#: Work budget of certify: the periodic route integrates over one period of w0, so a reference whose
#: slowest angular frequency is below this [rad/s] (period above 2 pi / 0.05 = 126 s) is not
#: certified ("inconclusive: work budget", exit 1) instead of integrating for minutes.
MIN_CERTIFY_FREQUENCY = 0.05
#: Work budget of certify: a reference oscillating faster than this [rad/s] is not certified (inconclusive,
#: exit 1); measured: 3 sin(1000 t) is certified in about 20 s, 3 sin(1e6 t) broke route (d) (infinite enclosure).
MAX_CERTIFY_FREQUENCY = 1000.0

# -- torus route (quasi-periodic w0 with two frequencies; issue 9) -------------------------------------
#: Grids (N_s along the flow, N_phi across it) tried by the torus route at each fraction, in order (the same
#: number of cells: the flow direction limits the dynamic model, the phi direction does not; measured).
TORUS_GRIDS = ((512, 96), (1024, 48))
#: A finer grid is tried at a fraction only when the coarser grid's float flow margin is below this (and the
#: jump passed): refining the flow direction divides a positive margin by about 4 (measured, dynamic (32)).
TORUS_REFINE_BELOW = 0.01
#: Fractions of the numeric Lyapunov-exponent estimate tried by the torus route, in order.
TORUS_FRACTIONS = (0.88, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
#: Over-rates g tried by the torus proposal: P is generated for lam + g (estimate - lam).
TORUS_OVERRATES = (0.5, 0.15)
#: Share of the over-rate spent on the jump margin (weight exp(2 kappa s), kappa = share * (lam_gen - lam)).
TORUS_JUMP_SHARE = 0.3
#: Integration step [s] and Runge-Kutta sub-steps per grid step of the torus proposal (float stage).
TORUS_STEP, TORUS_SUBSTEPS = 0.05, 4
#: Horizon [s] and phases of the numeric Lyapunov-exponent estimate that brackets the torus search.
TORUS_ESTIMATE_HORIZON, TORUS_ESTIMATE_PHASES = 600.0, 4

# -- torus-step route (route (e) with a discrete-step condition per cell; issue 9 item 1) -----------------
#: Grids (N_s, N_phi) tried by the torus-step route at each fraction, in order (measured in floats,
#: benchmarks/bench_torus_step.py: 128 x 192 holds at 88 % in the four dynamic cases, 128 x 384 at 95 %).
TORUS_STEP_GRIDS = ((128, 192), (128, 384))
#: Fractions of the numeric Lyapunov-exponent estimate tried by the torus-step route, in order.
TORUS_STEP_FRACTIONS = (0.95, 0.88, 0.8, 0.7, 0.6, 0.5)
#: Share of the over-rate spent on the jump margin (route (e)'s 0.3 leaves the jump positive at 88 %, measured).
TORUS_STEP_JUMP_SHARE = 0.6
#: Taylor order of the validated line transitions (the tail bound is about 4^-(order+1) Y(4h)).
TORUS_STEP_ORDER = 24
#: A float proposal is accepted when the exact check's interpolation term 2 e_int sqrt(cond) (cond: the nodes'
#: condition number) is at most this share of the float cell margin (the rest is left to the rounding and the radii).
TORUS_STEP_BUDGET = 0.5

# -- sampled-data certificate (certify --sample-time; issue 9 item 5) ------------------------------------
#: Fractions of the numeric discrete rate -ln(rho(Phi))/H tried for the certified sampled rate, in order.
SAMPLED_FRACTIONS = (0.995, 0.98, 0.95, 0.9, 0.8, 0.6, 0.4, 0.2)
#: Over-rate g: P solves the Stein equation for lam + g (estimate - lam), leaving an exact-check margin.
SAMPLED_OVERRATE = 0.5
#: Sub-intervals of [0, H] tried by the intersample check, in order (each an exact ball enclosure of Psi(s)).
SAMPLED_PIECES = (16, 64)
#: Relative widening of the numeric intersample factor gamma^2 before it is checked exactly.
SAMPLED_GAMMA_MARGIN = (0.05, 0.3)
#: Working precision [bits] of the ball-arithmetic matrix exponentials of the sampled check.
SAMPLED_PRECISION = 192
#: Decimal digits of a candidate sample time of the max_sample_time bisection (rounded down).
SAMPLED_TIME_DIGITS = 6
#: Bisection steps of max_sample_time (each candidate exactly checked).
SAMPLED_BISECTION_STEPS = 12
#: Growth factor of the numeric scan for the first sample time at which the linearized loop is unstable,
#: and the longest sample time [s] scanned.
SAMPLED_SCAN_FACTOR, SAMPLED_SCAN_MAX = 1.05, 100.0

# -- converging route (w0 -> w_inf as t -> oo, e.g. 2 - exp(-t); issue 9) -------------------------------
#: Join times T [s] tried by the converging route, in order (rational: the segment width T / N is exact).
CONVERGING_JOINS = (2, 4, 8, 16, 32)
#: The route accepts w0 when its enclosure on [CONVERGING_JOINS[-1], oo) is at most this wide [rad/s]
#: (and less than half as wide as on [CONVERGING_JOINS[0], oo): a settling, not an oscillating, signal).
CONVERGING_WIDTH = 0.05
#: The first join time whose tail rate reaches this fraction of -alpha(A(w_inf)) is used.
CONVERGING_TARGET = 0.99
#: Segments per second of [0, T] tried by the converging route, in order.
CONVERGING_STEPS = (64, 256)
#: (g, q) tried by the converging proposal: P on [0, T] is generated for lam (1 + g) with residual q p_min(P_inf) I.
CONVERGING_MARGINS = ((0.02, 1.0), (0.05, 1.0), (0.1, 4.0))

# -- tightness labels (issue 9) ---------------------------------------------------------------------------
#: A subsystem certificate whose rate is below this fraction of the numerical estimate of the true rate
#: (spectral abscissa, Floquet multipliers, QR Lyapunov exponent, the limit's spectral abscissa) is
#: labelled conservative in the text and in the JSON (``tightness``, informational).
CONSERVATIVE_FRACTION = 0.5

# -- parallel work (formation_verify.parallel: sweeps and Monte Carlo on dask.distributed; issue 10) ----
#: Seconds to connect to a running scheduler (``--scheduler``) before giving up (exit 2).
CONNECT_TIMEOUT = 10.0
#: Seconds to wait for the first worker of a running scheduler before giving up (exit 2).
WORKER_WAIT_TIMEOUT = 20.0
#: Seconds a cluster may have no worker mid-run before the run fails instead of hanging.
NO_WORKER_TIMEOUT = 60.0
#: Seconds between checks of the cluster while waiting for results.
POLL_INTERVAL = 1.0
#: dask settings of a local cluster that ``--workers`` starts (its scheduler and nannies live in this process,
#: its workers share the cores with it): the event-loop tick, the nannies' memory monitor and the system monitor
#: at lower frequency and no statistical profiler in the workers (a thread sampling the task's stack every 10 ms;
#: it feeds the dashboard, which these clusters do not serve).  Measured on 2 cores, an idle 2-worker cluster:
#: this process 0.31 -> 0.09 s of CPU per 10 s.
LOCAL_CLUSTER_DASK_CONFIG = {"distributed.admin.tick.interval": "1s",
                             "distributed.worker.memory.monitor-interval": "1s",
                             "distributed.admin.system-monitor.interval": "2s",
                             "distributed.worker.profile.enabled": False}
#: Most local worker processes ``--workers`` starts.
MAX_LOCAL_WORKERS = 256
#: Most grid points of one sweep axis (a 200 x 200 grid is 40 000 certifications).
SWEEP_MAX_AXIS_POINTS = 200
#: Sweep grid points per cluster task: guided batches from SWEEP_MAX_BATCH down to SWEEP_BATCH as the grid is
#: worked off (amortizes dask's per-task overhead, a few ms of CPU per task; results do not depend on it).
SWEEP_BATCH = 4
SWEEP_MAX_BATCH = 32
#: Guided batches (``parallel.guided_batches``): each batch is the remaining items / (GUIDED_PARTS x threads).
GUIDED_PARTS = 4
