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

use std::any::Any;
use std::cell::UnsafeCell;
use std::hint::spin_loop;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::Thread;
use std::time::{Duration, Instant};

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
    slot: UnsafeCell<Slot>,
    /// Tasks the partner thread has run (for tests: proof that the hand-off happens).
    runs: AtomicU64,
    /// When the latest call began, in ns since `epoch`.
    last_call: AtomicU64,
    epoch: Instant,
    /// The partner's handle, set before the partner is published.
    thread: OnceLock<Thread>,
}

// SAFETY: `slot` is accessed by one thread at a time as the module docs argue; every other
// field is atomic or immutable after publication.
unsafe impl Sync for Partner {}

impl Partner {
    /// The partner thread's loop: wait for a posting, claim it, run it, report.
    fn serve(&self) {
        loop {
            let mut since = Instant::now();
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
                spin_loop();
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(64) && since.elapsed() > SPIN {
                    self.sleeping.store(true, Ordering::SeqCst);
                    if self.state.load(Ordering::SeqCst) != POSTED {
                        std::thread::park();
                    }
                    self.sleeping.store(false, Ordering::SeqCst);
                    since = Instant::now();
                }
            }
            // SAFETY: this thread claimed the posting (point 2 of the module docs): the caller
            // neither touches the slot nor returns until `DONE`, and the task is `Send`.
            let slot = unsafe { &mut *self.slot.get() };
            let task = slot.task.take().expect("a posted slot holds a task");
            // SAFETY: the closure behind `task` is alive until `DONE` (point 4).
            let res = catch_unwind(AssertUnwindSafe(|| unsafe { (*task)() }));
            slot.panic = res.err();
            self.runs.fetch_add(1, Ordering::Relaxed);
            self.state.store(DONE, Ordering::Release);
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
        let p: &'static Partner = Box::leak(Box::new(Partner {
            busy: AtomicBool::new(false),
            state: AtomicU8::new(IDLE),
            sleeping: AtomicBool::new(false),
            slot: UnsafeCell::new(Slot {
                task: None,
                panic: None,
            }),
            runs: AtomicU64::new(0),
            last_call: AtomicU64::new(0),
            epoch: Instant::now(),
            thread: OnceLock::new(),
        }));
        let handle = std::thread::Builder::new()
            .name("oac2-partner".into())
            .spawn(move || p.serve())
            .ok()?;
        p.thread.set(handle.thread().clone()).ok()?;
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
    let Some(p) = partner().filter(|p| {
        p.busy
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_ok()
    }) else {
        let r = b();
        a();
        return r;
    };
    let now = p.epoch.elapsed().as_nanos() as u64;
    let prev = p.last_call.swap(now, Ordering::Relaxed);
    if p.sleeping.load(Ordering::SeqCst) {
        // Parked: run both halves here; wake it if the calls come in a tight loop.
        if now.saturating_sub(prev) < WAKE_WINDOW.as_nanos() as u64
            && let Some(t) = p.thread.get()
        {
            t.unpark();
        }
        p.busy.store(false, Ordering::Release);
        let r = b();
        a();
        return r;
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
    unsafe { (*p.slot.get()).task = Some(task) };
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

/// Finishes a posting: reclaims and runs it, or waits until the partner is done; on drop too,
/// so [`join`] cannot unwind while the partner still uses the caller's closure.
struct Finish {
    p: &'static Partner,
    task: Task,
    armed: bool,
}

impl Finish {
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
            unsafe { (*p.slot.get()).task = None };
            p.busy.store(false, Ordering::Release);
            let task = self.task;
            // SAFETY: the closure lives in `join`'s frame and only this thread reaches it now.
            return catch_unwind(AssertUnwindSafe(|| unsafe { (*task)() })).err();
        }
        let since = Instant::now();
        while p.state.load(Ordering::Acquire) != DONE {
            spin_loop();
            if since.elapsed() > CALLER_SPIN {
                std::thread::yield_now();
            }
        }
        // SAFETY: `DONE` was Acquired (point 3): the partner no longer touches the slot.
        let panic = unsafe { (*p.slot.get()).panic.take() };
        p.state.store(IDLE, Ordering::Relaxed);
        p.busy.store(false, Ordering::Release);
        panic
    }
}

impl Drop for Finish {
    fn drop(&mut self) {
        // Unwinding from the caller's half: wait (or run the task), drop its panic if any.
        let _ = self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
