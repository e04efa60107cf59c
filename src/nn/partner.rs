//! A persistent partner thread that takes one half of a few-microsecond computation (the second
//! critic of a one-state `h + H`, [`super::qub`]) while the caller does the other half, so the
//! two halves run on two cores and each core's L2 keeps one half's weights.
//!
//! A rayon join from outside the pool costs a wake-up and a latch (tens of µs) — more than the
//! work. Here one thread, created on first use, waits for work by spinning on an atomic for
//! [`SPIN`] and then parks. [`join`] posts the task to an awake partner, runs its own half, then
//! either finds the task still unclaimed and runs it itself ("reclaim", so a descheduled
//! partner never delays the caller by more than the task itself) or spins until the partner
//! has finished it. A parked partner is left out of the call (waking it takes longer than the
//! task) and woken only when calls come in a tight loop ([`WAKE_WINDOW`]).
//!
//! Only one caller at a time uses the partner (a try-lock); others, and calls made while the
//! partner is busy, run both halves inline. The partner never waits on anything but its own
//! slot, so no caller — a rayon worker, several threads, the partner's own task — can deadlock.
//! Where a half runs changes no bits: each half is the same code on the same data either way.
//!
//! # Safety argument
//! The task is a type-erased pointer to a closure on the caller's stack. (1) The caller writes
//! the slot only while it holds the try-lock and the state is `IDLE`, when the partner does not
//! touch it. (2) The partner reads the slot only after claiming the posting by a
//! `POSTED → RUNNING` compare-exchange (Acquire, pairing with the caller's Release store of
//! `POSTED`), so it sees the caller's writes; a reclaimed posting is never read by the partner.
//! (3) The partner publishes its writes (the panic payload) by a Release store of `DONE`, which
//! the caller Acquires before reading them. (4) [`join`] does not return or unwind before the
//! posting is reclaimed or `DONE` (a drop guard waits), so the closure outlives every use, and
//! the closure is `Send`, so running it on the partner is allowed. (5) Parking cannot lose a
//! wake-up: the partner stores `sleeping = true` then re-reads the state, the caller stores
//! `POSTED` then reads `sleeping`, all `SeqCst`, so at least one of them sees the other's store;
//! `unpark` before `park` makes `park` return at once.
//!
//! The primitives come from [`super::sync`], so the same code runs under the `loom` model
//! checker (`RUSTFLAGS="--cfg loom"`; the `loom_model` tests below) as well as under Miri.

use super::sync::{
    AtomicBool, AtomicU8, AtomicU64, Cell, JoinHandle, Ordering, Stopwatch, Thread, spin_loop,
    thread,
};
use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::OnceLock;
use std::time::Duration;

/// How long the partner spins for new work after its last task before it parks (a park and
/// wake-up costs tens of µs; a caller posting within this window pays none of it).
pub const SPIN: Duration = Duration::from_micros(50);

/// A parked partner is not handed the current call (its wake-up takes longer than the task);
/// it is woken for the calls to come only if the previous call began less than this long ago
/// (a tight loop of calls), so a caller that calls rarely (a training step between calls)
/// never pays for wake-ups.
pub const WAKE_WINDOW: Duration = Duration::from_micros(500);

/// How long the caller spins for a running task before it also yields its time slice (the
/// partner may have been descheduled on a busy machine).
const CALLER_SPIN: Duration = Duration::from_micros(20);

const IDLE: u8 = 0;
const POSTED: u8 = 1;
const RUNNING: u8 = 2;
const DONE: u8 = 3;

/// A task with its lifetime erased (see the safety argument in the module docs).
type Task = *mut (dyn FnMut() + Send + 'static);

/// What the caller and the partner exchange; accessed only as the state machine allows.
struct Slot {
    task: Option<Task>,
    panic: Option<Box<dyn Any + Send>>,
}

struct Partner {
    /// Held by the one caller that currently uses the partner.
    busy: AtomicBool,
    /// `IDLE → POSTED` (caller) `→ RUNNING` (partner) `→ DONE` (partner) `→ IDLE` (caller), or
    /// `POSTED → IDLE` (caller, reclaim).
    state: AtomicU8,
    /// The partner is about to park or parked.
    sleeping: AtomicBool,
    /// Set once, by `Partner::shutdown` (tests only): the partner thread returns.
    stop: AtomicBool,
    slot: Cell<Slot>,
    /// Tasks the partner thread has run (for tests: proof that the hand-off happens).
    runs: AtomicU64,
    /// When the latest call began, in ns since `epoch`.
    last_call: AtomicU64,
    epoch: Stopwatch,
    /// The partner's handle, set before the partner is published.
    thread: OnceLock<Thread>,
}

// SAFETY: `slot` is accessed by one thread at a time as the module docs argue; every other
// field is atomic or immutable after publication.
unsafe impl Sync for Partner {}

impl Partner {
    fn new() -> Self {
        Partner {
            busy: AtomicBool::new(false),
            state: AtomicU8::new(IDLE),
            sleeping: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            slot: Cell::new(Slot {
                task: None,
                panic: None,
            }),
            runs: AtomicU64::new(0),
            last_call: AtomicU64::new(0),
            epoch: Stopwatch::start(),
            thread: OnceLock::new(),
        }
    }

    /// Spawns the partner thread and records its handle (before `self` is handed to callers).
    fn start(&'static self) -> std::io::Result<JoinHandle<()>> {
        let handle = thread::Builder::new()
            .name("oac2-partner".into())
            .spawn(move || self.serve())?;
        // `start` is called once per partner, so the cell is still empty.
        let _ = self.thread.set(handle.thread().clone());
        Ok(handle)
    }

    /// The partner thread's loop: wait for a posting, claim it, run it, report; return once
    /// [`Partner::stop`] is set.
    fn serve(&self) {
        loop {
            let mut since = Stopwatch::start();
            let mut spins = 0u32;
            loop {
                if self.state.load(Ordering::Relaxed) == POSTED
                    && self
                        .state
                        .compare_exchange(POSTED, RUNNING, Ordering::Acquire, Ordering::Relaxed)
                        .is_ok()
                {
                    break;
                }
                if self.stop.load(Ordering::Relaxed) {
                    return;
                }
                spin_loop();
                spins = spins.wrapping_add(1);
                if (cfg!(loom) || spins.is_multiple_of(64)) && since.exceeded(SPIN) {
                    self.sleeping.store(true, Ordering::SeqCst);
                    if self.state.load(Ordering::SeqCst) != POSTED
                        && !self.stop.load(Ordering::SeqCst)
                    {
                        thread::park();
                    }
                    self.sleeping.store(false, Ordering::SeqCst);
                    since = Stopwatch::start();
                }
            }
            // SAFETY: this thread claimed the posting (point 2 of the module docs): the caller
            // neither touches the slot nor returns until `DONE`, and the task is `Send`.
            let task = unsafe { self.slot.with_mut(|s| s.task.take()) };
            let task = task.expect("a posted slot holds a task");
            // SAFETY: the closure behind `task` is alive until `DONE` (point 4).
            let res = catch_unwind(AssertUnwindSafe(|| unsafe { (*task)() }));
            // SAFETY: as above, the slot is still this thread's until `DONE`.
            unsafe { self.slot.with_mut(|s| s.panic = res.err()) };
            self.runs.fetch_add(1, Ordering::Relaxed);
            self.state.store(DONE, Ordering::Release);
        }
    }

    /// Makes the partner thread return (tests; the process's partner runs until exit). Waits
    /// until no call uses the partner, then keeps it: later calls run inline.
    #[cfg(test)]
    fn shutdown(&self) {
        while self
            .busy
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            spin_loop();
        }
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.get() {
            t.unpark();
        }
    }
}

static PARTNER: OnceLock<Option<&'static Partner>> = OnceLock::new();

/// The process's partner, started on first use; `None` on a one-core machine or if the thread
/// cannot be spawned (then every [`join`] runs inline).
fn partner() -> Option<&'static Partner> {
    *PARTNER.get_or_init(|| {
        if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
            return None;
        }
        let p: &'static Partner = Box::leak(Box::new(Partner::new()));
        p.start().ok()?;
        Some(p)
    })
}

/// How many tasks the partner thread has run so far (0 if it was never started).
pub fn partner_runs() -> u64 {
    PARTNER
        .get()
        .copied()
        .flatten()
        .map_or(0, |p| p.runs.load(Ordering::Relaxed))
}

/// Runs `a` and `b` and returns `b`'s result once both are done: `a` on the partner thread if
/// it is free and awake (else on the caller, after `b`), `b` on the caller. A panic in either is
/// propagated after both finished.
pub fn join<A: FnOnce() + Send, R>(a: A, b: impl FnOnce() -> R) -> R {
    join_on(partner(), a, b)
}

/// [`join`] with the partner `p` (`None`: both halves inline).
fn join_on<A: FnOnce() + Send, R>(p: Option<&Partner>, a: A, b: impl FnOnce() -> R) -> R {
    let Some(p) = p.filter(|p| {
        p.busy
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_ok()
    }) else {
        return inline(a, b);
    };
    let now = p.epoch.nanos();
    let prev = p.last_call.swap(now, Ordering::Relaxed);
    if p.sleeping.load(Ordering::SeqCst) {
        // Parked: run both halves here; wake it if the calls come in a tight loop.
        if now.saturating_sub(prev) < WAKE_WINDOW.as_nanos() as u64
            && let Some(t) = p.thread.get()
        {
            t.unpark();
        }
        p.busy.store(false, Ordering::Release);
        return inline(a, b);
    }
    let mut a = Some(a);
    let mut f = move || {
        if let Some(a) = a.take() {
            a()
        }
    };
    let ptr: *mut (dyn FnMut() + Send + '_) = &mut f;
    // SAFETY: only the lifetime is erased; the pointer is not used after `join` returns (point 4
    // of the module docs).
    let task: Task = unsafe { std::mem::transmute(ptr) };
    // SAFETY: we hold `busy` and the state is `IDLE` (point 1).
    unsafe { p.slot.with_mut(|s| s.task = Some(task)) };
    p.state.store(POSTED, Ordering::SeqCst);
    if p.sleeping.load(Ordering::SeqCst)
        && let Some(t) = p.thread.get()
    {
        t.unpark();
    }

    let mut fin = Finish {
        p,
        task,
        armed: true,
    };
    let r = b();
    if let Some(e) = fin.finish() {
        resume_unwind(e);
    }
    r
}

/// Both halves on the caller, `b` first; `a` runs even if `b` panics (then `b`'s panic is
/// propagated and `a`'s, if any, dropped, as when the partner has `a`).
fn inline<A: FnOnce(), R>(a: A, b: impl FnOnce() -> R) -> R {
    match catch_unwind(AssertUnwindSafe(b)) {
        Ok(r) => {
            a();
            r
        }
        Err(e) => {
            let _ = catch_unwind(AssertUnwindSafe(a));
            resume_unwind(e)
        }
    }
}

/// Finishes a posting: reclaims and runs it, or waits until the partner is done; on drop too,
/// so [`join`] cannot unwind while the partner still uses the caller's closure.
struct Finish<'p> {
    p: &'p Partner,
    task: Task,
    armed: bool,
}

impl Finish<'_> {
    /// The panic payload of the task, if it panicked.
    fn finish(&mut self) -> Option<Box<dyn Any + Send>> {
        if !std::mem::replace(&mut self.armed, false) {
            return None;
        }
        let p = self.p;
        if p.state
            .compare_exchange(POSTED, IDLE, Ordering::Acquire, Ordering::Relaxed)
            .is_ok()
        {
            // Reclaimed: the partner never saw this task. Release the partner first (the
            // task may itself call `join`), then run the task here.
            // SAFETY: we hold `busy` and the state is `IDLE` again (point 1).
            unsafe { p.slot.with_mut(|s| s.task = None) };
            p.busy.store(false, Ordering::Release);
            let task = self.task;
            // SAFETY: the closure lives in `join`'s frame and only this thread reaches it now.
            return catch_unwind(AssertUnwindSafe(|| unsafe { (*task)() })).err();
        }
        let since = Stopwatch::start();
        while p.state.load(Ordering::Acquire) != DONE {
            spin_loop();
            if !cfg!(loom) && since.exceeded(CALLER_SPIN) {
                thread::yield_now();
            }
        }
        // SAFETY: `DONE` was Acquired (point 3): the partner no longer touches the slot.
        let panic = unsafe { p.slot.with_mut(|s| s.panic.take()) };
        p.state.store(IDLE, Ordering::Relaxed);
        p.busy.store(false, Ordering::Release);
        panic
    }
}

impl Drop for Finish<'_> {
    fn drop(&mut self) {
        // Unwinding from the caller's half: wait (or run the task), drop its panic if any.
        let _ = self.finish();
    }
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_private_partner_runs_jobs_propagates_panics_and_shuts_down() {
        let p: &'static Partner = Box::leak(Box::new(Partner::new()));
        let handle = p.start().unwrap();
        // At least 200 calls, and until the partner thread took some (the caller reclaims a
        // posting the partner has not claimed yet, which on a busy machine can be many: the
        // partner may not be scheduled for a while, so the bound is time, with a yield now and
        // then to give it a core).
        let start = Instant::now();
        for i in 0u64.. {
            if cfg!(miri) {
                // Under Miri a call takes so long that the partner parks between calls and
                // no call starts within `WAKE_WINDOW` of the last to wake it (CI failed so):
                // wake it here, and let the caller's half yield to it, so that the hand-off
                // itself is what Miri checks.
                while p.sleeping.load(Ordering::SeqCst) {
                    if let Some(t) = p.thread.get() {
                        t.unpark();
                    }
                    std::thread::yield_now();
                }
            }
            let mut x = 0;
            let y = join_on(
                Some(p),
                || {
                    x = i;
                    if cfg!(miri) {
                        std::thread::yield_now();
                    }
                },
                || i + 1,
            );
            assert_eq!((x, y), (i, i + 1));
            if i >= 200 && p.runs.load(Ordering::Relaxed) > 0 {
                break;
            }
            if i % 1024 == 1023 {
                std::thread::yield_now();
            }
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "the partner thread took no job in 120 s of calls"
            );
        }
        let r = catch_unwind(AssertUnwindSafe(|| {
            join_on(Some(p), || panic!("half a"), || 1)
        }));
        assert!(r.is_err());
        let mut x = 0;
        assert_eq!(join_on(Some(p), || x = 3, || 4), 4);
        assert_eq!(x, 3);
        p.shutdown();
        handle.join().unwrap();
        // The partner is gone: calls still finish, inline, and a panic of the caller's half
        // still comes after the other half ran.
        let runs = p.runs.load(Ordering::Relaxed);
        assert_eq!(join_on(Some(p), || x = 9, || 1), 1);
        assert_eq!((x, p.runs.load(Ordering::Relaxed)), (9, runs));
        let r = catch_unwind(AssertUnwindSafe(|| {
            join_on(Some(p), || x = 10, || -> u64 { panic!("half b") })
        }));
        assert!(r.is_err());
        assert_eq!(x, 10);
    }

    #[test]
    fn join_runs_both_halves_and_returns_the_callers_result() {
        for i in 0..1000u64 {
            let mut x = 0u64;
            let y = join(|| x = i * 3, || i + 1);
            assert_eq!((x, y), (i * 3, i + 1));
        }
    }

    #[test]
    fn join_propagates_a_panic_of_the_partner_half() {
        let r = std::panic::catch_unwind(|| join(|| panic!("half a"), || 1));
        assert!(r.is_err());
        // The partner is usable afterwards.
        let mut x = 0;
        assert_eq!(join(|| x = 5, || 2), 2);
        assert_eq!(x, 5);
    }

    #[test]
    // A liveness check against the wall clock (20 s of 100 µs windows), not a memory-safety one:
    // Miri's emulated clock and scheduler make it meaningless there.
    #[cfg_attr(miri, ignore = "wall-clock liveness, not memory safety")]
    fn a_parked_partner_is_skipped_then_woken_by_a_tight_loop_of_calls() {
        let mut x = 0;
        assert_eq!(join(|| x = 1, || 1), 1);
        // Let it park (it spins for SPIN, then parks).
        std::thread::sleep(SPIN * 40);
        assert_eq!(join(|| x = 2, || 2), 2);
        assert_eq!(x, 2);
        let before = partner_runs();
        // Calls in a tight loop (well inside the wake window). The caller's half waits up to
        // 100 µs for the other half, so a woken partner can claim it even on a loaded machine
        // (with a trivial caller half the caller reclaims before the partner is scheduled).
        let start = std::time::Instant::now();
        let mut i = 0u64;
        while start.elapsed() < Duration::from_secs(20) {
            let done = AtomicBool::new(false);
            let mut y = 0;
            let r = join(
                || {
                    y = i;
                    done.store(true, Ordering::Release);
                },
                || {
                    let t = Instant::now();
                    while !done.load(Ordering::Acquire) && t.elapsed() < Duration::from_micros(100)
                    {
                        spin_loop();
                    }
                    i + 1
                },
            );
            assert_eq!((r, y), (i + 1, i));
            if partner_runs() > before {
                return;
            }
            i += 1;
        }
        panic!("the partner never woke up in 20 s of calls");
    }

    #[test]
    fn nested_and_concurrent_joins_finish() {
        std::thread::scope(|s| {
            for t in 0..4u64 {
                s.spawn(move || {
                    for i in 0..500u64 {
                        let (mut a, mut b) = (0, 0);
                        let c = join(|| a = join(|| b = t + i, || t * i), || t + 2 * i);
                        assert_eq!((a, b, c), (t * i, t + i, t + 2 * i));
                    }
                });
            }
        });
    }
}

/// The loom model of the hand-off: every interleaving of the caller(s) and the partner thread
/// (up to a preemption bound) through the real code above, with loom's atomics, parking and
/// slot cell (see [`super::sync`]). Loom reports a data race on the slot, a deadlock (a lost
/// wake-up: every thread parked or spinning with no one to move on), a thread left running,
/// or a failed assertion; the jobs' effects are relaxed stores into loom atomics, so a caller
/// that returned without a happens-before edge to the job could read the old value.
///
/// `RUSTFLAGS="--cfg loom" cargo test --manifest-path loom-model/Cargo.toml` (that crate compiles
/// this file and `sync.rs` alone, with loom's runtime optimised; a step of `.ci/run`);
/// `LOOM_MAX_PREEMPTIONS` overrides the bound.
#[cfg(all(test, loom))]
mod loom_model {
    use super::*;
    use std::sync::atomic::AtomicUsize as StdCount;

    /// Preemptions per execution unless `LOOM_MAX_PREEMPTIONS` says otherwise.
    const PREEMPTIONS: usize = 4;

    /// The payload of the jobs' deliberate panics (silenced in the output).
    const PANIC: &str = "oac2 loom model: deliberate panic";

    /// Runs `f` as a loom model; returns the number of executions in which the partner
    /// thread ran at least one job and the number in which it ran none.
    fn model(f: impl Fn(&'static Partner) + Sync + Send + 'static) -> (usize, usize) {
        static QUIET: std::sync::Once = std::sync::Once::new();
        QUIET.call_once(|| {
            let default = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                if info.payload().downcast_ref::<&str>() != Some(&PANIC) {
                    default(info)
                }
            }));
        });
        let counts = std::sync::Arc::new([StdCount::new(0), StdCount::new(0)]);
        let c = counts.clone();
        let mut b = loom::model::Builder::new();
        b.preemption_bound.get_or_insert(PREEMPTIONS);
        b.check(move || {
            let p: &'static Partner = Box::leak(Box::new(Partner::new()));
            let handle = p.start().unwrap();
            f(p);
            p.shutdown();
            handle.join().unwrap();
            let ran = p.runs.load(Ordering::Relaxed) > 0;
            c[usize::from(!ran)].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        });
        let r = [0, 1].map(|i| counts[i].load(std::sync::atomic::Ordering::Relaxed));
        eprintln!("loom: {} executions, {} with a hand-off", r[0] + r[1], r[0]);
        (r[0], r[1])
    }

    /// One call: the caller's result, and the job's (relaxed) write seen after `join_on`.
    fn one_call(p: &Partner, v: u64) {
        let x = AtomicU64::new(0);
        let r = join_on(Some(p), || x.store(v, Ordering::Relaxed), || v + 1);
        assert_eq!((r, x.load(Ordering::Relaxed)), (v + 1, v));
    }

    #[test]
    fn one_job_is_handed_off_or_reclaimed_and_then_the_partner_stops() {
        let (handed, inline) = model(|p| one_call(p, 7));
        // Both the hand-off and the caller-only paths (reclaim, parked partner) were explored.
        assert!(handed > 0 && inline > 0, "{handed} / {inline}");
    }

    #[test]
    fn repeated_jobs_each_finish_before_join_returns() {
        let (handed, _) = model(|p| {
            for v in 1..=3 {
                one_call(p, v);
            }
        });
        assert!(handed > 0);
    }

    #[test]
    fn a_panic_in_either_half_is_propagated_after_both_finished() {
        let (handed, _) = model(|p| {
            let r = catch_unwind(AssertUnwindSafe(|| {
                join_on(Some(p), || std::panic::panic_any(PANIC), || 1)
            }));
            assert!(r.is_err(), "the job's panic reaches the caller");
            let x = AtomicU64::new(0);
            let r = catch_unwind(AssertUnwindSafe(|| {
                join_on(
                    Some(p),
                    || x.store(5, Ordering::Relaxed),
                    || -> u64 { std::panic::panic_any(PANIC) },
                )
            }));
            // Unwinding from the caller's half waited for (or ran) the job.
            assert!(r.is_err());
            assert_eq!(x.load(Ordering::Relaxed), 5);
            one_call(p, 9);
        });
        assert!(handed > 0);
    }

    #[test]
    fn two_callers_share_one_partner() {
        let (handed, _) = model(|p| {
            let other = thread::spawn(move || one_call(p, 20));
            one_call(p, 10);
            other.join().unwrap();
        });
        assert!(handed > 0);
    }
}
