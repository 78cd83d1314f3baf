//! The device tests: decode, solve and act on the reference artifact of a memory profile,
//! checked against the host's results in [`firmware_sim::reference`].
//!
//! On `thumbv7em-none-eabihf` this is a Cortex-M4 firmware image for QEMU's `mps2-an386`
//! board (`cargo run --profile firmware -p firmware-sim --bin device-tests --target
//! thumbv7em-none-eabihf`, runner in `.cargo/config.toml`), with `--features flash-1mib` in the
//! 1 MiB-flash layout on its `k = 16` basis: it prints through semihosting,
//! counts instructions with SysTick under `-icount`, measures the stack high-water mark by
//! painting, and exits with status 0 only if every test passed. On the host it runs the same
//! table (without instruction counts), which is how `cargo run -p firmware-sim --bin
//! device-tests [--features flash-1mib]` checks the table itself.
#![cfg_attr(target_os = "none", no_std, no_main)]

use core::fmt::{self, Write};
use firmware_sim::app::{App, Budget};
use firmware_sim::flash::{Flash, FlashError};
#[cfg(not(any(feature = "flash-1mib", feature = "microbit")))]
use firmware_sim::reference as profile;
#[cfg(feature = "flash-1mib")]
use firmware_sim::reference::flash_1mib as profile;
#[cfg(feature = "microbit")]
use firmware_sim::reference::microbit as profile;
use firmware_sim::reference::Case;
use firmware_sim::sim::plant::GridPlant;
use firmware_sim::sim::rig::Rig;
use firmware_sim::sim::wire::Wire;
use profile::{ARTIFACT, CASES, ENV, K};
use psm_core::{
    fixed::PassWeights, greedy_action, Artifact, DecodeError, Reward, RewardError, SolveError,
    SolveStatus, Solver, SolverConfig,
};

/// Largest relative objective gap to the exact optimum a device solve may have: the solver's
/// certified gap tolerance.
const MAX_GAP: f64 = 1.0e-3;

/// Bytes per page of the device's basis flash.
#[cfg(not(feature = "microbit"))]
const SLOT_PAGE_BYTES: usize = 4096;

/// Bytes per page of the device's basis flash: the nRF51's 1 KiB NVMC pages.
#[cfg(feature = "microbit")]
const SLOT_PAGE_BYTES: usize = 1024;

/// Bytes of the device's basis flash: two 1 MiB slots (the `SLOTS` region of `memory.x`).
#[cfg(not(any(feature = "flash-1mib", feature = "microbit")))]
const SLOTS_BYTES: usize = 2 << 20;

/// Bytes of the device's basis flash: two 464 KiB slots (the `SLOTS` region of
/// `memory-1mib.x`).
#[cfg(feature = "flash-1mib")]
const SLOTS_BYTES: usize = 928 << 10;

/// Bytes of the device's basis flash: two 40 KiB slots (the `SLOTS` region of
/// `memory-microbit.x`).
#[cfg(feature = "microbit")]
const SLOTS_BYTES: usize = 80 << 10;

/// The machine and memory layout the tests run in.
const PROFILE: &str = if cfg!(not(target_os = "none")) {
    "the host"
} else if cfg!(feature = "flash-1mib") {
    "Cortex-M4F, 1 MiB flash"
} else if cfg!(feature = "microbit") {
    "Cortex-M0 (nRF51822, 256 KiB flash, 16 KiB RAM)"
} else {
    "Cortex-M4F"
};

/// What the tests need from the machine they run on.
trait Platform {
    /// Writes formatted output.
    fn print(&mut self, args: fmt::Arguments<'_>);
    /// Instructions retired so far, where the machine can count them.
    fn instructions(&self) -> Option<u64>;
}

/// Counts passed and failed tests and prints one line per test.
struct Runner<'p, P: Platform> {
    platform: &'p mut P,
    passed: u32,
    failed: u32,
    max_solve_instructions: u64,
    max_tick_instructions: u64,
    /// The direct solves measured so far, their instructions and their floors
    /// (`passes · rows · k` multiply-adds).
    solves: Solves,
}

/// What the direct solves of the reference cases cost, summed over the solves.
#[derive(Default)]
struct Solves {
    count: u64,
    instructions: u64,
    floor: u64,
}

/// A bounded line buffer, so that test details need no heap.
struct Line {
    buf: [u8; 200],
    len: usize,
}

impl Line {
    fn new() -> Self {
        Line {
            buf: [0; 200],
            len: 0,
        }
    }

    fn as_str(&self) -> &str {
        let bytes = self.buf.get(..self.len).unwrap_or(&[]);
        core::str::from_utf8(bytes).unwrap_or("<non-UTF-8 detail>")
    }
}

impl Write for Line {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &byte in s.as_bytes() {
            // Truncate silently at a character boundary: details are informative only.
            if self.len == self.buf.len() {
                break;
            }
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = byte;
                self.len += 1;
            }
        }
        Ok(())
    }
}

impl<'p, P: Platform> Runner<'p, P> {
    fn check(&mut self, name: &str, result: Result<Line, Line>) {
        let (tag, detail) = match &result {
            Ok(detail) => {
                self.passed += 1;
                ("ok  ", detail)
            }
            Err(detail) => {
                self.failed += 1;
                ("FAIL", detail)
            }
        };
        self.platform
            .print(format_args!("{tag} {name}: {}\n", detail.as_str()));
    }

    fn measure<T>(&mut self, f: impl FnOnce() -> T) -> (T, Option<u64>) {
        let before = self.platform.instructions();
        let value = f();
        let after = self.platform.instructions();
        (value, before.zip(after).map(|(b, a)| a.saturating_sub(b)))
    }
}

macro_rules! line {
    ($($arg:tt)*) => {{
        let mut line = Line::new();
        let _ = write!(line, $($arg)*);
        line
    }};
}

#[inline(never)]
fn decode_tests<P: Platform>(runner: &mut Runner<'_, P>) -> Option<Artifact<'static>> {
    let (decoded, instructions) = runner.measure(|| Artifact::decode(ARTIFACT));
    let artifact = match decoded {
        Ok(a) if a.k() == K && a.env() == ENV.as_bytes() => {
            runner.check(
                "decode",
                Ok(line!(
                    "{} bytes, {} cells, k {}, {} rows, {} instructions",
                    ARTIFACT.len(),
                    a.n_states(),
                    a.k(),
                    a.n_rows(),
                    Count(instructions)
                )),
            );
            Some(a)
        }
        Ok(a) => {
            runner.check("decode", Err(line!("env {:?}, k {}", a.env(), a.k())));
            None
        }
        Err(e) => {
            runner.check("decode", Err(line!("{e}")));
            None
        }
    };
    let truncated = ARTIFACT
        .get(..ARTIFACT.len().saturating_sub(1))
        .unwrap_or(&[]);
    runner.check(
        "decode rejects a truncated artifact",
        match Artifact::decode(truncated) {
            Err(e) => Ok(line!("{e}")),
            Ok(_) => Err(line!("accepted")),
        },
    );
    // A header with one flipped bit, in RAM: the magic or the CRC catches it.
    let mut header = [0u8; 64];
    for (dst, src) in header.iter_mut().zip(ARTIFACT) {
        *dst = *src;
    }
    if let Some(byte) = header.get_mut(1) {
        *byte ^= 0x10;
    }
    runner.check(
        "decode rejects a corrupted header",
        match Artifact::decode(&header) {
            Err(DecodeError::BadMagic) | Err(DecodeError::TooShort) => Ok(line!("rejected")),
            Err(e) => Ok(line!("{e}")),
            Ok(_) => Err(line!("accepted")),
        },
    );
    artifact
}

/// Reference cases whose `w` the kernel test runs the row pass at.
const KERNEL_POINTS: usize = 3;

/// The row pass's dot product (the DSP kernel on Cortex-M4) and its decided runs (the assembly
/// loop on Cortex-M4, the integer test before the filter on Cortex-M0) against their portable
/// references on every row of the artifact, at the first [`KERNEL_POINTS`] reference cases' `w`
/// and at a `w` that saturates `ŵ`.
#[inline(never)]
fn kernel_test<P: Platform>(runner: &mut Runner<'_, P>, artifact: &Artifact<'_>) {
    let mut extreme = [0.0f32; K];
    for (j, x) in extreme.iter_mut().enumerate() {
        *x = if j % 3 == 0 { -1.0 } else { 1.0 };
    }
    let points = CASES
        .iter()
        .take(KERNEL_POINTS)
        .map(|case| case.w)
        .chain([extreme]);
    let (mut rows, mut mismatches, mut sum) = (0u32, 0u32, 0i64);
    let (mut runs, mut run_mismatches) = (0u32, 0u32);
    let (_, instructions) = runner.measure(|| {
        for w in points {
            let pass = PassWeights::<K>::quantize(&w);
            // The pass's decided runs (the assembly loop on Cortex-M4) against the portable
            // loop, from every row where a run stops, with a tolerance as the solver's and a
            // threshold that stops most runs early.
            let n = artifact.n_rows();
            // The reference basis has no negative scale or offset: the assembly loop runs.
            let nonnegative = psm_core::fixed::rows_nonnegative(artifact.parts());
            run_mismatches += u32::from(!nonnegative);
            for filter in [
                pass.filter(1.0e-3, 1.0e-4, 0.0),
                pass.filter(0.0, 0.0, 1.0e-4),
            ] {
                // Rows not known to be nonnegative: where the assembly loop runs
                // (`assembly_run`: `K` of 16 or 32 on the DSP extension) it decides none (the
                // solver reads them in `f32`); elsewhere the portable loop runs, with its sign
                // check.
                let unknown = filter.for_nonnegative_rows(false);
                let run = pass.decided_run(artifact.parts(), 0, n, &unknown);
                let expected = if psm_core::fixed::assembly_run(K) {
                    0
                } else {
                    pass.decided_run_portable(artifact.parts(), 0, n, &unknown)
                };
                runs += 1;
                run_mismatches += u32::from(run != expected);
                let filter = filter.for_nonnegative_rows(nonnegative);
                let mut index = 0;
                while index < n {
                    let run = pass.decided_run(artifact.parts(), index, n - index, &filter);
                    let portable =
                        pass.decided_run_portable(artifact.parts(), index, n - index, &filter);
                    runs += 1;
                    run_mismatches += u32::from(run != portable);
                    index += run + 1;
                }
            }
            for row in artifact.rows() {
                let Ok(q) = <&[u8; K]>::try_from(row.q) else {
                    mismatches += 1;
                    continue;
                };
                let (fast, portable) = (pass.dot(q), pass.dot_portable(q));
                rows += 1;
                mismatches += u32::from(fast != portable);
                sum += i64::from(fast);
            }
        }
    });
    let result = if mismatches == 0 && run_mismatches == 0 && rows > 0 && runs > 100 {
        Ok(line!(
            "{} kernel equals the portable one on {rows} rows (checksum {sum}) and in {runs} decided runs{}, {} instructions",
            psm_core::fixed::KERNEL,
            if psm_core::fixed::SOFT_FLOAT {
                " (with the integer test)"
            } else {
                ""
            },
            Count(instructions)
        ))
    } else {
        Err(line!(
            "{mismatches} of {rows} rows and {run_mismatches} of {runs} runs differ"
        ))
    };
    runner.check("row pass kernel", result);
}

/// The solver's Cholesky factorization (the FPU kernel on the Cortex-M4F) against its portable
/// loop, bit for bit, on matrices `BBᵀ/n + I/10` of sizes 5 and `K` from fixed draws, each
/// also with one pivot made zero, negative, infinite or NaN (at a row of either parity).
#[cfg(target_abi = "eabihf")]
#[inline(never)]
fn cholesky_test<P: Platform>(runner: &mut Runner<'_, P>) {
    fn compare<const N: usize>(seed: u64) -> (u32, u32, u32) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut b = [[0.0f32; N]; N];
        b.iter_mut()
            .flatten()
            .for_each(|x| *x = rng.random_range(-1.0..1.0));
        let mut spd = [[0.0f32; N]; N];
        for (i, row) in spd.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                let dot: f32 = b[i].iter().zip(&b[j]).map(|(p, q)| p * q).sum();
                *x = dot / N as f32 + if i == j { 0.1 } else { 0.0 };
            }
        }
        let (mut cases, mut mismatches, mut failed) = (0, 0, 0);
        let pivots = [
            None,
            Some(0.0),
            Some(-1.0),
            Some(f32::INFINITY),
            Some(f32::NAN),
        ];
        for (n, pivot) in pivots.into_iter().enumerate() {
            let mut h = spd;
            if let Some(v) = pivot {
                let i = (n * 7 + seed as usize) % N;
                h[i][i] = v;
            }
            let mut portable = h;
            let ok = psm_core::solver::cholesky(&mut h);
            let ok_portable = psm_core::solver::cholesky_portable(&mut portable);
            let same = h.iter().flatten().zip(portable.iter().flatten());
            cases += 1;
            failed += u32::from(!ok);
            mismatches += u32::from(
                ok != ok_portable || same.into_iter().any(|(x, y)| x.to_bits() != y.to_bits()),
            );
        }
        (cases, mismatches, failed)
    }
    let (mut cases, mut mismatches, mut failed) = (0, 0, 0);
    for seed in 1..=4u64 {
        for (c, m, f) in [compare::<5>(seed), compare::<K>(seed)] {
            cases += c;
            mismatches += m;
            failed += f;
        }
    }
    let result = if mismatches == 0 && failed == 4 * 2 * 4 {
        Ok(line!(
            "the kernel equals the portable loop on {cases} matrices ({failed} with a bad pivot)"
        ))
    } else {
        Err(line!(
            "{mismatches} of {cases} matrices differ, {failed} failed (expected {})",
            4 * 2 * 4
        ))
    };
    runner.check("cholesky", result);
}

#[inline(never)]
fn reward_tests<P: Platform>(runner: &mut Runner<'_, P>, artifact: &Artifact<'_>) {
    let mut solver = Solver::<K>::new();
    let cases: [(&str, &[(u16, f32)]); 3] = [
        ("a NaN reward is rejected", &[(3, f32::NAN)]),
        ("a cell out of range is rejected", &[(u16::MAX, 1.0)]),
        ("a huge reward is rejected", &[(3, 1e9)]),
    ];
    for (name, rewards) in cases {
        let result = solver.start(artifact, &Reward::Sparse(rewards), &SolverConfig::DEFAULT);
        runner.check(
            name,
            match result {
                Err(SolveError::Reward(
                    e @ (RewardError::NonFinite
                    | RewardError::CellOutOfRange { .. }
                    | RewardError::TooLarge),
                )) => Ok(line!("{e}")),
                Err(e) => Err(line!("unexpected error {e}")),
                Ok(()) => Err(line!("accepted")),
            },
        );
    }
}

#[inline(never)]
fn solve_test<P: Platform>(runner: &mut Runner<'_, P>, artifact: &Artifact<'_>, case: &Case<K>) {
    let mut solver = Solver::<K>::new();
    let reward = Reward::Sparse(case.rewards);
    let (solved, instructions) =
        runner.measure(|| solver.solve(artifact, &reward, &SolverConfig::DEFAULT));
    let result = match solved {
        Err(e) => Err(line!("{e}")),
        Ok(solution) => {
            if let Some(n) = instructions {
                runner.max_solve_instructions = runner.max_solve_instructions.max(n);
                runner.solves.count += 1;
                runner.solves.instructions += n;
                runner.solves.floor +=
                    u64::from(solution.passes) * artifact.n_rows() as u64 * K as u64;
            }
            // Signed: within their tolerances the rows allow a `w` slightly above the exact
            // optimum, which the certificate (a bound from above) does not have to cover.
            let below = (case.exact_objective - f64::from(solution.objective))
                / case.exact_objective.abs().max(f64::MIN_POSITIVE);
            let gap = below.abs();
            let identical = solution
                .w
                .iter()
                .zip(&case.w)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            let mut agree = 0;
            for (s, &expected) in case.actions.iter().enumerate() {
                if greedy_action(artifact, &solution.w, &reward, s) == Some(usize::from(expected)) {
                    agree += 1;
                }
            }
            let ok_status = matches!(
                solution.status,
                SolveStatus::Converged | SolveStatus::Repaired
            );
            let detail = line!(
                "gap {below:+.1e} (certified {:.1e}), violation {:.1e}, w {}, actions {agree}/{}, {} passes, {} instructions",
                solution.relative_gap_bound(),
                solution.max_violation,
                if identical { "bit-identical" } else { "DIFFERS" },
                case.actions.len(),
                solution.passes,
                Count(instructions)
            );
            // The certificate must cover the true gap (up to f32 rounding of the objective).
            let certified = f64::from(solution.relative_gap_bound()) >= below - 1e-5;
            if gap <= MAX_GAP
                && certified
                && solution.max_excess <= 0.0
                && identical
                && agree == case.actions.len()
                && ok_status
            {
                Ok(detail)
            } else {
                Err(detail)
            }
        }
    };
    runner.check(case.name, result);
}

/// Largest map (`width · height`) the device-side plant is built for.
const MAX_GRID: usize = if cfg!(feature = "microbit") { 64 } else { 1024 };

/// Bytes the scripted line buffers each way.
const WIRE_BYTES: usize = if cfg!(feature = "microbit") {
    512
} else {
    1024
};

/// The whole application on the device: the reference basis is uploaded over the scripted
/// link into the flash slots, the first case is sent as a task message and solved in bounded
/// ticks, and the robot (a slip-free plant over the basis's own map) is driven from every cell.
#[inline(never)]
fn app_loop_test<P: Platform, F: Flash>(
    runner: &mut Runner<'_, P>,
    artifact: &Artifact<'static>,
    case: &Case<K>,
    flash: Result<F, FlashError>,
) {
    let name = line!("app loop {}", case.name);
    let flash = match flash {
        Ok(flash) => flash,
        Err(e) => return runner.check(name.as_str(), Err(line!("flash: {e}"))),
    };
    let mut walls = [true; MAX_GRID];
    let Some(plant) = GridPlant::of_artifact(artifact, &mut walls, 1) else {
        return runner.check(
            name.as_str(),
            Err(line!("map larger than {MAX_GRID} cells")),
        );
    };
    let mut rig = boot_rig(flash, plant);
    let (uploaded, upload_instructions) = runner.measure(|| rig.upload(1, ARTIFACT));
    let upload_ticks = rig.stats().ticks;
    let stored = rig.app.storage().active_bytes() == Some(ARTIFACT);
    if let Err(e) = uploaded {
        return runner.check(name.as_str(), Err(line!("upload: {e:?}")));
    }
    // The tick that answers the task message already runs up to a tick's budget of passes,
    // so the exchange as a whole (its ticks and the rig's framing) bounds that tick.
    let before = rig.stats().ticks;
    let (sent, exchange) = runner.measure(|| rig.set_task(1, case.rewards));
    if let Err(e) = sent {
        return runner.check(name.as_str(), Err(line!("set task: {e:?}")));
    }
    // Then solve in bounded ticks while standing in cell 0, as the controller does before it
    // moves.
    let (mut solve_ticks, mut max_passes, mut max_tick) = (
        rig.stats().ticks - before,
        rig.stats().max_passes,
        exchange.unwrap_or(0),
    );
    while !rig.app.controller().is_solved() && solve_ticks < 10_000 {
        let (tick, instructions) = runner.measure(|| rig.tick());
        solve_ticks += 1;
        max_passes = max_passes.max(tick.passes);
        max_tick = max_tick.max(instructions.unwrap_or(0));
    }
    // Then one episode from every start cell, acting one step per tick.
    let goal = |cell: (u16, u16)| {
        case.rewards
            .iter()
            .any(|&(s, r)| r > 0.0 && artifact.cell(usize::from(s)) == Some(cell))
    };
    let mut reached = 0u16;
    for (start, &horizon) in case.horizons.iter().enumerate() {
        let Some((r, c)) = artifact.cell(start) else {
            continue;
        };
        rig.plant.reset((usize::from(r), usize::from(c)));
        for _ in 0..horizon {
            if goal(rig.plant.sense()) {
                break;
            }
            let (tick, instructions) = runner.measure(|| rig.tick());
            max_passes = max_passes.max(tick.passes);
            max_tick = max_tick.max(instructions.unwrap_or(0));
        }
        if goal(rig.plant.sense()) {
            reached += 1;
        }
    }
    runner.max_tick_instructions = runner.max_tick_instructions.max(max_tick);
    let identical = rig.app.controller().weights().is_some_and(|w| {
        w.iter()
            .zip(&case.w)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    });
    let counted = runner.platform.instructions().is_some();
    let detail = line!(
        "upload {} B in {upload_ticks} ticks ({} instructions), solved in {solve_ticks} ticks, w {}, goal from {reached}/{} starts (host {}), max {max_passes} passes and {} instructions per tick",
        ARTIFACT.len(),
        Count(upload_instructions.filter(|_| counted)),
        if identical { "bit-identical" } else { "DIFFERS" },
        case.horizons.len(),
        case.reached,
        Count(Some(max_tick).filter(|_| counted))
    );
    let ok = stored && identical && reached == case.reached && max_passes <= Budget::DEFAULT.passes;
    runner.check(name.as_str(), if ok { Ok(detail) } else { Err(detail) });
}

/// The application booted on `flash`, with the scripted line and `plant` around it. A function
/// of its own, never inlined, so that the values it assembles the bench from are off the stack
/// before the test runs (each is another copy of the application in the Cortex-M0's 16 KiB).
#[inline(never)]
fn boot_rig<F: Flash>(flash: F, plant: GridPlant<'_>) -> Rig<F, GridPlant<'_>, K, WIRE_BYTES> {
    Rig::new(
        App::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT),
        Wire::new(),
        plant,
    )
}

/// An optional count, printed as `n/a` where the machine cannot count.
struct Count(Option<u64>);

impl fmt::Display for Count {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(n) => write!(f, "{n}"),
            None => f.write_str("n/a"),
        }
    }
}

/// Runs every test, the application's on `flash` (the basis slots); returns whether all passed.
/// Each test is a function of its own that is never inlined, so that only one test's state is on
/// the stack at a time (the Cortex-M0's 16 KiB of RAM hold one, not all of them).
fn run<P: Platform, F: Flash>(
    platform: &mut P,
    flash: Result<F, FlashError>,
    stack_high_water: impl FnOnce() -> Option<usize>,
) -> bool {
    platform.print(format_args!(
        "device-tests: psm-core on {PROFILE} (solver workspace {} bytes for k = {K})\n",
        Solver::<K>::WORKSPACE_BYTES
    ));
    let mut runner = Runner {
        platform,
        passed: 0,
        failed: 0,
        max_solve_instructions: 0,
        max_tick_instructions: 0,
        solves: Solves::default(),
    };
    if let Some(artifact) = decode_tests(&mut runner) {
        kernel_test(&mut runner, &artifact);
        reward_tests(&mut runner, &artifact);
        // Every solve takes seconds of device time: the first case is solved by the whole
        // application (uploaded basis, task message, bounded ticks), the others by the solver.
        if let Some((first, rest)) = CASES.split_first() {
            app_loop_test(&mut runner, &artifact, first, flash);
            for case in rest {
                solve_test(&mut runner, &artifact, case);
            }
        }
    }
    // Only the Cortex-M4F has a kernel to compare: elsewhere the solver runs the loop itself.
    #[cfg(target_abi = "eabihf")]
    cholesky_test(&mut runner);
    if CASES.is_empty() {
        runner.check(
            "reference cases",
            Err(line!("none: regenerate expected.rs")),
        );
    }
    let (passed, failed) = (runner.passed, runner.failed);
    let (solve, tick) = (runner.max_solve_instructions, runner.max_tick_instructions);
    let solves = &runner.solves;
    if runner.platform.instructions().is_some() && solves.count > 0 {
        let mean = solves.instructions / solves.count;
        let per_mac = solves.instructions as f64 / solves.floor.max(1) as f64;
        runner.platform.print(format_args!(
            "solves: {} direct, {mean} instructions on average ({per_mac:.2} per multiply-add of passes · rows · k), {solve} at most\n",
            solves.count
        ));
        runner
            .platform
            .print(format_args!("budget instructions_per_solve_mean {mean}\n"));
        runner
            .platform
            .print(format_args!("budget instructions_per_solve {solve}\n"));
        runner
            .platform
            .print(format_args!("budget instructions_per_tick {tick}\n"));
    }
    if let Some(bytes) = stack_high_water() {
        runner
            .platform
            .print(format_args!("budget stack_high_water {bytes}\n"));
    }
    runner
        .platform
        .print(format_args!("{passed} passed, {failed} failed\n"));
    failed == 0
}

#[cfg(not(target_os = "none"))]
fn main() -> std::process::ExitCode {
    struct Host;
    impl Platform for Host {
        fn print(&mut self, args: fmt::Arguments<'_>) {
            print!("{args}");
        }
        fn instructions(&self) -> Option<u64> {
            None
        }
    }
    let mut slots = vec![0u8; SLOTS_BYTES];
    let flash = firmware_sim::flash::MemFlash::new(&mut slots, SLOT_PAGE_BYTES);
    if run(&mut Host, flash, || None) {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::FAILURE
    }
}

#[cfg(target_os = "none")]
mod device {
    //! The bare-metal side: reset entry, the instruction counter, stack painting, semihosting
    //! output and exit, and the basis flash as each machine has it.

    use super::{run, Platform, SLOTS_BYTES, SLOT_PAGE_BYTES};
    use core::fmt::{self, Write};
    use cortex_m_rt::{entry, exception, ExceptionFrame};
    use cortex_m_semihosting::{debug, hio};

    /// The word painted over the free stack.
    const PAINT: u32 = 0xDEAD_BEEF;
    /// Bytes below the current stack pointer left unpainted at entry.
    const PAINT_GUARD: usize = 256;

    /// The basis flash (`.slots` in memory.x), never initialized, so the device boots with
    /// whatever it holds and must find no valid slot in it.
    #[link_section = ".slots"]
    static mut SLOTS: [u8; SLOTS_BYTES] = [0; SLOTS_BYTES];

    extern "C" {
        static _stack_start: u32;
        static __sheap: u32;
    }

    struct Qemu {
        out: Option<hio::HostStream>,
        clock: clock::Clock,
    }

    impl Platform for Qemu {
        fn print(&mut self, args: fmt::Arguments<'_>) {
            if let Some(out) = self.out.as_mut() {
                let _ = out.write_fmt(args);
            }
        }

        fn instructions(&self) -> Option<u64> {
            Some(self.clock.instructions())
        }
    }

    #[cfg(not(feature = "microbit"))]
    mod clock {
        //! Instructions from SysTick: under `-icount shift=0` every instruction takes 1 ns, and
        //! mps2-an386's SysTick counts the 25 MHz core clock, one tick per 40 instructions; an
        //! interrupt at each wrap extends the 24-bit counter.

        use core::sync::atomic::{AtomicU32, Ordering};
        use cortex_m::peripheral::syst::SystClkSource;
        use cortex_m_rt::exception;

        /// SysTick reload value (the counter is 24 bits wide).
        const RELOAD: u32 = 0x00FF_FFFF;
        /// Instructions per SysTick tick.
        const INSTRUCTIONS_PER_TICK: u64 = 40;

        static WRAPS: AtomicU32 = AtomicU32::new(0);

        #[exception]
        fn SysTick() {
            WRAPS.fetch_add(1, Ordering::Relaxed);
        }

        /// The running SysTick.
        pub struct Clock;

        impl Clock {
            /// Starts SysTick from zero.
            pub fn start() -> Clock {
                if let Some(mut p) = cortex_m::Peripherals::take() {
                    p.SYST.set_clock_source(SystClkSource::Core);
                    p.SYST.set_reload(RELOAD);
                    p.SYST.clear_current();
                    p.SYST.enable_interrupt();
                    p.SYST.enable_counter();
                }
                Clock
            }

            /// Instructions retired since [`Clock::start`].
            pub fn instructions(&self) -> u64 {
                loop {
                    let before = WRAPS.load(Ordering::Relaxed);
                    let current = cortex_m::peripheral::SYST::get_current();
                    if WRAPS.load(Ordering::Relaxed) == before {
                        let ticks = u64::from(before) * (u64::from(RELOAD) + 1)
                            + u64::from(RELOAD - current);
                        return ticks * INSTRUCTIONS_PER_TICK;
                    }
                }
            }
        }
    }

    #[cfg(feature = "microbit")]
    mod mmio {
        //! The nRF51's peripheral registers, each used by one driver of this image only.

        /// Writes `value` to the register at `address`.
        pub fn write(address: usize, value: u32) {
            // SAFETY: an nRF51 peripheral register (the callers' constants), owned by its caller.
            unsafe { core::ptr::write_volatile(address as *mut u32, value) }
        }

        /// Reads the register at `address`.
        pub fn read(address: usize) -> u32 {
            // SAFETY: as in `write`.
            unsafe { core::ptr::read_volatile(address as *const u32) }
        }
    }

    #[cfg(feature = "microbit")]
    mod clock {
        //! Instructions from the nRF51's TIMER0: the nRF51822's Cortex-M0 has no DWT cycle
        //! counter and no SysTick (QEMU's microbit emulates a SysTick all the same, which the
        //! chip does not have), so the tests run TIMER0 as a 32-bit timer at 16 MHz (prescaler 0)
        //! and read it by its capture task. Under `-icount shift=0` every instruction takes 1 ns,
        //! so a timer tick is 62.5 instructions; a read that sees the counter below the previous
        //! one counts a wrap, which is exact as long as reads are less than 268 s of device time
        //! apart (the tests read it around every tick).

        use super::mmio;
        use core::cell::Cell;

        /// TIMER0's registers.
        const TIMER0: usize = 0x4000_8000;
        const TASKS_START: usize = 0x000;
        const TASKS_CAPTURE0: usize = 0x040;
        const MODE: usize = 0x504;
        const BITMODE: usize = 0x508;
        const PRESCALER: usize = 0x510;
        const CC0: usize = 0x540;
        /// BITMODE's value for a 32-bit counter.
        const BITMODE_32: u32 = 3;

        fn write(offset: usize, value: u32) {
            mmio::write(TIMER0 + offset, value);
        }

        /// The running TIMER0 and the wraps seen so far.
        pub struct Clock {
            last: Cell<u32>,
            wraps: Cell<u64>,
        }

        impl Clock {
            /// Starts TIMER0 from zero in timer mode, 32 bits, 16 MHz.
            pub fn start() -> Clock {
                write(MODE, 0);
                write(BITMODE, BITMODE_32);
                write(PRESCALER, 0);
                write(TASKS_START, 1);
                Clock {
                    last: Cell::new(0),
                    wraps: Cell::new(0),
                }
            }

            /// Instructions retired since [`Clock::start`].
            pub fn instructions(&self) -> u64 {
                write(TASKS_CAPTURE0, 1);
                let now = mmio::read(TIMER0 + CC0);
                if now < self.last.get() {
                    self.wraps.set(self.wraps.get() + 1);
                }
                self.last.set(now);
                let ticks = (self.wraps.get() << 32) | u64::from(now);
                ticks * 125 / 2
            }
        }
    }

    #[cfg(feature = "microbit")]
    mod nvmc {
        //! The nRF51's flash controller (NVMC) as the basis flash. Like the chip, QEMU's microbit
        //! ignores stores to flash unless CONFIG enables writing, applies them as NOR
        //! programming (`old & new`), and erases a 1 KiB page when its address is written to
        //! ERASEPAGE with erasing enabled.

        use super::{mmio, SLOT_PAGE_BYTES};
        use firmware_sim::flash::{Flash, FlashError, WORD};

        /// The NVMC's registers.
        const NVMC: usize = 0x4001_E000;
        const READY: usize = 0x400;
        const CONFIG: usize = 0x504;
        const ERASEPAGE: usize = 0x508;
        /// CONFIG's values: read only, write enabled, erase enabled.
        const REN: u32 = 0;
        const WEN: u32 = 1;
        const EEN: u32 = 2;

        fn write(offset: usize, value: u32) {
            mmio::write(NVMC + offset, value);
        }

        fn wait_ready() {
            while mmio::read(NVMC + READY) & 1 == 0 {}
        }

        /// Whole flash pages driven by the NVMC and read in place.
        pub struct Nvmc {
            base: *mut u8,
            len: usize,
        }

        impl Nvmc {
            /// The flash at `pages`, or [`FlashError::BadGeometry`] unless it is whole,
            /// page-aligned pages.
            ///
            /// # Safety
            ///
            /// `pages` must be the chip's flash, valid for as long as the driver lives and
            /// changed by nothing else.
            pub unsafe fn new(pages: *mut [u8]) -> Result<Nvmc, FlashError> {
                let (base, len) = (pages.cast::<u8>(), pages.len());
                if !len.is_multiple_of(SLOT_PAGE_BYTES)
                    || !(base as usize).is_multiple_of(SLOT_PAGE_BYTES)
                {
                    return Err(FlashError::BadGeometry);
                }
                Ok(Nvmc { base, len })
            }
        }

        impl Flash for Nvmc {
            fn page_size(&self) -> usize {
                SLOT_PAGE_BYTES
            }

            fn capacity(&self) -> usize {
                self.len
            }

            fn erase_page(&mut self, page: usize) -> Result<(), FlashError> {
                if page >= self.len / SLOT_PAGE_BYTES {
                    return Err(FlashError::OutOfRange);
                }
                write(CONFIG, EEN);
                wait_ready();
                write(
                    ERASEPAGE,
                    self.base as u32 + (page * SLOT_PAGE_BYTES) as u32,
                );
                wait_ready();
                write(CONFIG, REN);
                Ok(())
            }

            fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError> {
                if !offset.is_multiple_of(WORD) {
                    return Err(FlashError::Misaligned);
                }
                if offset.checked_add(WORD).is_none_or(|end| end > self.len) {
                    return Err(FlashError::OutOfRange);
                }
                write(CONFIG, WEN);
                wait_ready();
                // SAFETY: a word-aligned word of the pages this driver owns (checked above).
                unsafe {
                    core::ptr::write_volatile(
                        self.base.add(offset).cast::<u32>(),
                        u32::from_le_bytes(word),
                    );
                }
                wait_ready();
                write(CONFIG, REN);
                Ok(())
            }

            fn read(&self) -> &[u8] {
                // SAFETY: the driver's pages, changed only through `&mut self`.
                unsafe { core::slice::from_raw_parts(self.base, self.len) }
            }
        }
    }

    /// Paints the free stack below the current frame; returns the painted range.
    fn paint_stack() -> (usize, usize) {
        let bottom = core::ptr::addr_of!(__sheap) as usize;
        let sp = cortex_m::register::msp::read() as usize;
        let top = sp.saturating_sub(PAINT_GUARD) & !3;
        let mut p = bottom;
        while p < top {
            // SAFETY: [__sheap, sp - guard) is RAM that nothing uses yet (no heap, stack above).
            unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
            p += 4;
        }
        (bottom, top)
    }

    /// Bytes of stack ever used: from the stack's top down to the lowest overwritten word.
    fn high_water((bottom, top): (usize, usize)) -> usize {
        let mut p = bottom;
        // SAFETY: reads of the range painted above.
        while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
            p += 4;
        }
        (core::ptr::addr_of!(_stack_start) as usize).saturating_sub(p)
    }

    #[entry]
    fn main() -> ! {
        let painted = paint_stack();
        let mut qemu = Qemu {
            out: hio::hstdout().ok(),
            clock: clock::Clock::start(),
        };
        let slots = core::ptr::addr_of_mut!(SLOTS);
        // SAFETY: SLOTS is the basis flash, used by nothing but this driver.
        #[cfg(feature = "microbit")]
        let flash = unsafe { nvmc::Nvmc::new(slots) };
        // SAFETY: the only reference ever made to SLOTS, taken once here at reset.
        #[cfg(not(feature = "microbit"))]
        let flash = firmware_sim::flash::MemFlash::new(unsafe { &mut *slots }, SLOT_PAGE_BYTES);
        let ok = run(&mut qemu, flash, || Some(high_water(painted)));
        exit(ok)
    }

    /// Ends the QEMU session with the tests' status.
    fn exit(ok: bool) -> ! {
        debug::exit(if ok {
            debug::EXIT_SUCCESS
        } else {
            debug::EXIT_FAILURE
        });
        loop {
            cortex_m::asm::wfi();
        }
    }

    /// A fault (a stack overflowing the RAM, say) fails the run instead of hanging it.
    #[exception]
    unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
        if let Ok(mut out) = hio::hstdout() {
            let _ = writeln!(out, "hard fault at pc {:#010x}", frame.pc());
        }
        exit(false)
    }

    #[panic_handler]
    fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
        if let Ok(mut out) = hio::hstdout() {
            let _ = writeln!(out, "panic: {info}");
        }
        exit(false)
    }
}
