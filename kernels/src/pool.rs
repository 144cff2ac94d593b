//! A persistent fork-join thread pool for one inference session, and block
//! dispatch over disjoint output slices.
//!
//! The pool is made once (with the session) and its workers live until it is
//! dropped: no thread is spawned per call. Work is split into **fixed blocks
//! whose boundaries do not depend on the number of threads**; each block is
//! computed by exactly one thread with the same code and shapes, so results
//! are bit-identical whatever the thread count or the order blocks are taken.
//! [`run_team`] runs one closure on every thread with a barrier between its
//! steps, for work split differently from step to step (the engine's
//! layers of at most 64 rows); the same rule holds for its tasks.
//! [`Pool::new_pinned`] pins the workers to CPUs.

use std::marker::PhantomData;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

/// How long an idle worker spins on the next job before it sleeps: covers the
/// gaps between the phases of one prediction without a wake-up cost, and
/// keeps an idle session from burning a core.
const SPIN_ITERATIONS: u32 = 1 << 16;

/// A spinning worker yields its core once per this many spins.
const YIELD_EVERY: u32 = 64;

/// How long the caller spins on unfinished workers before it starts yielding.
const CALLER_SPINS: u32 = 1 << 12;

/// How long [`run_team`] waits for workers to join before it runs the step
/// with the threads it has: a spinning worker joins within a fraction of a
/// microsecond (or one `yield` later), a sleeping one takes milliseconds.
const TEAM_JOIN: std::time::Duration = std::time::Duration::from_micros(5);

/// The job: a type-erased `&(dyn Fn(tid, team size) + Sync)`, valid for one epoch.
type Job = *const (dyn Fn(usize, usize) + Sync + 'static);

/// `Shared::state`: the epoch in bits 16.., [`CLOSED`], and the number of
/// workers that joined the epoch's job in the bits below.
const CLOSED: u64 = 1 << 15;
const JOINED: u64 = CLOSED - 1;

/// Who runs a job ([`Pool::run`]).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Mode {
    /// Every worker (the caller waits for each to join).
    All,
    /// The caller, and the workers that join before the caller has finished
    /// its own call; a worker that comes later skips the job. For work that
    /// any thread may take, so that a sleeping worker costs no waiting.
    Offer,
    /// The caller and the workers that join within [`TEAM_JOIN`]; then
    /// the team is fixed and its size passed to every member.
    Team,
}

struct Shared {
    /// Epoch, closed flag and joined count (see [`CLOSED`]).
    state: AtomicU64,
    /// Joined workers that have finished the current job.
    done: AtomicUsize,
    /// The current job's [`Mode`], as `Mode as u8`.
    mode: AtomicU8,
    job: Mutex<Option<SendJob>>,
    wake: Condvar,
    /// Workers waiting on `wake` (so that a job for spinning workers costs
    /// no system call).
    sleepers: AtomicUsize,
    panicked: AtomicBool,
    shutdown: AtomicBool,
    /// The first worker that could not pin itself: its CPU and the OS error.
    pin_error: Mutex<Option<(usize, std::io::Error)>>,
}

#[derive(Clone, Copy)]
struct SendJob(Job);
// SAFETY: the pointee is `Sync` (shared calls from several threads are fine)
// and `Pool::run` keeps it alive until every worker that joined has finished.
unsafe impl Send for SendJob {}

/// A pool of `threads - 1` worker threads; the caller is thread 0.
pub struct Pool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    threads: usize,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("threads", &self.threads)
            .finish()
    }
}

impl Pool {
    /// A pool that runs work on `threads` threads in all (the caller and
    /// `threads - 1` workers). Each worker warms up its GEMM buffers first.
    pub fn new(threads: usize) -> std::io::Result<Pool> {
        Pool::start(threads, &[])
    }

    /// [`Pool::new`] with `cpus.len()` threads in all, worker `i` (`1..`)
    /// pinned to logical CPU `cpus[i]` before it does anything else.
    /// `cpus[0]` is the caller's: the pool does not change the affinity of a
    /// thread it does not own; pin the thread that will run predictions with
    /// [`pin_current_thread`]. Fails if a worker cannot be pinned (a CPU
    /// that does not exist or that this process may not use; not Linux).
    pub fn new_pinned(cpus: &[usize]) -> std::io::Result<Pool> {
        if cpus.is_empty() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "no CPUs to pin to",
            ));
        }
        let pool = Pool::start(cpus.len(), cpus)?;
        let failed = pool
            .shared
            .pin_error
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        match failed {
            Some((cpu, e)) => Err(std::io::Error::new(
                e.kind(),
                format!("cannot pin a worker thread to CPU {cpu}: {e}"),
            )),
            None => Ok(pool),
        }
    }

    fn start(threads: usize, cpus: &[usize]) -> std::io::Result<Pool> {
        let threads = threads.max(1);
        let shared = Arc::new(Shared {
            state: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            mode: AtomicU8::new(Mode::All as u8),
            job: Mutex::new(None),
            wake: Condvar::new(),
            sleepers: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            pin_error: Mutex::new(None),
        });
        let mut workers = Vec::with_capacity(threads - 1);
        for tid in 1..threads {
            let shared = Arc::clone(&shared);
            let cpu = cpus.get(tid).copied();
            let handle = std::thread::Builder::new()
                .name(format!("transmotion-worker-{tid}"))
                .spawn(move || worker(&shared, threads, cpu))?;
            workers.push(handle);
        }
        let pool = Pool {
            shared,
            workers,
            threads,
        };
        // Wait until every worker has started, pinned itself and warmed up
        // (a no-op job runs only after `warm_up_thread`): otherwise a worker's
        // start-up allocations could land after `new` returns, inside a
        // prediction that does not happen to wait for that worker (seen as a
        // flaky no-allocation test at N = 1).
        pool.broadcast(&|_| {});
        Ok(pool)
    }

    /// Number of threads work runs on, the caller included.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `f(tid)` for every `tid in 0..threads` (0 on the calling thread)
    /// and returns when all have finished. Does not allocate.
    pub fn broadcast(&self, f: &(dyn Fn(usize) + Sync)) {
        self.run(&|tid, _| f(tid), Mode::All);
    }

    /// Runs `f(tid, team)` on the caller (`tid` 0) and on the workers that
    /// join as `mode` allows, each with a distinct `tid < team`; returns when
    /// all of them have finished. Does not allocate.
    fn run(&self, f: &(dyn Fn(usize, usize) + Sync), mode: Mode) {
        if self.threads == 1 {
            f(0, 1);
            return;
        }
        let s = &*self.shared;
        let workers = (self.threads - 1) as u64;
        // SAFETY: only the lifetime is erased. The pointer is published for
        // this epoch only, and this function does not return until every
        // worker that joined the epoch has finished calling it; the epoch is
        // closed before that, so no other worker can join.
        let job: Job = unsafe { std::mem::transmute::<&(dyn Fn(usize, usize) + Sync), Job>(f) };
        // No worker of the last epoch still counts: `run` waited for them.
        s.done.store(0, Ordering::Relaxed);
        {
            let mut slot = s.job.lock().unwrap_or_else(|e| e.into_inner());
            *slot = Some(SendJob(job));
            s.mode.store(mode as u8, Ordering::Relaxed);
            let epoch = (s.state.load(Ordering::Relaxed) >> 16) + 1;
            s.state.store(epoch << 16, Ordering::Release);
        }
        if s.sleepers.load(Ordering::SeqCst) > 0 {
            s.wake.notify_all();
        }
        let close = || (s.state.fetch_or(CLOSED, Ordering::AcqRel) & JOINED) as usize;
        let (mine, joined) = match mode {
            Mode::Team => {
                let start = std::time::Instant::now();
                let mut spins = 0u32;
                while s.state.load(Ordering::Acquire) & JOINED < workers {
                    // The clock is read every 16 spins (about 20 ns a read).
                    if spins % 16 == 15 && start.elapsed() >= TEAM_JOIN {
                        break;
                    }
                    std::hint::spin_loop();
                    spins += 1;
                }
                let joined = close();
                (catch_unwind(AssertUnwindSafe(|| f(0, 1 + joined))), joined)
            }
            Mode::Offer => {
                let mine = catch_unwind(AssertUnwindSafe(|| f(0, self.threads)));
                (mine, close())
            }
            Mode::All => {
                let mine = catch_unwind(AssertUnwindSafe(|| f(0, self.threads)));
                wait_until(|| s.state.load(Ordering::Acquire) & JOINED == workers);
                (mine, close())
            }
        };
        wait_until(|| s.done.load(Ordering::Acquire) == joined);
        *s.job.lock().unwrap_or_else(|e| e.into_inner()) = None;
        // Clear the workers' flag first, so that a panic on both sides
        // (a team's poisoned barrier) does not poison the next job.
        let worker_panicked = s.panicked.swap(false, Ordering::SeqCst);
        if let Err(payload) = mine {
            std::panic::resume_unwind(payload);
        }
        if worker_panicked {
            panic!("a transmotion worker thread panicked");
        }
    }
}

/// Spins briefly on `ready`, then yields between checks, so that a worker
/// preempted by another process gets the core back instead of the caller
/// burning its time slice.
fn wait_until(ready: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !ready() {
        if spins < CALLER_SPINS {
            std::hint::spin_loop();
            spins += 1;
        } else {
            std::thread::yield_now();
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        let s = &*self.shared;
        {
            let _slot = s.job.lock().unwrap_or_else(|e| e.into_inner());
            s.shutdown.store(true, Ordering::SeqCst);
            s.state.fetch_add(1 << 16, Ordering::SeqCst);
        }
        s.wake.notify_all();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

fn worker(s: &Shared, threads: usize, cpu: Option<usize>) {
    if let Some(cpu) = cpu {
        if let Err(e) = pin_current_thread(cpu) {
            let mut slot = s.pin_error.lock().unwrap_or_else(|e| e.into_inner());
            slot.get_or_insert((cpu, e));
        }
    }
    crate::gemm::warm_up_thread();
    let epoch = || s.state.load(Ordering::Acquire) >> 16;
    let mut seen = 0u64;
    loop {
        // Spin briefly, then sleep until the epoch moves. The spin yields
        // now and then: a worker woken after an idle spell may have been
        // placed on the caller's core, where pure spinning would take the
        // caller's time (spaced-out unpinned predictions became several
        // times slower: benches/notes.md); yielding lets the caller run
        // until the scheduler moves this thread to the free core.
        let mut spins = 0;
        while epoch() == seen && spins < SPIN_ITERATIONS {
            if spins % YIELD_EVERY == YIELD_EVERY - 1 {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
            spins += 1;
        }
        if epoch() == seen {
            let mut slot = s.job.lock().unwrap_or_else(|e| e.into_inner());
            // Counted before the epoch is checked under the lock that `run`
            // publishes under: `run` sees the count, or this sees the epoch.
            s.sleepers.fetch_add(1, Ordering::SeqCst);
            while epoch() == seen {
                slot = s.wake.wait(slot).unwrap_or_else(|e| e.into_inner());
            }
            s.sleepers.fetch_sub(1, Ordering::SeqCst);
        }
        if s.shutdown.load(Ordering::SeqCst) {
            return;
        }
        // Join the newest job if it is still open; a closed one is skipped.
        let mut state = s.state.load(Ordering::Acquire);
        seen = state >> 16;
        let index = loop {
            if state >> 16 != seen || state & CLOSED != 0 {
                break None;
            }
            match s.state.compare_exchange_weak(
                state,
                state + 1,
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => break Some((state & JOINED) as usize),
                Err(now) => state = now,
            }
        };
        let Some(index) = index else { continue };
        let job = *s.job.lock().unwrap_or_else(|e| e.into_inner());
        let team = if s.mode.load(Ordering::Relaxed) == Mode::Team as u8 {
            // The team is fixed when `run` closes the epoch.
            loop {
                let now = s.state.load(Ordering::Acquire);
                if now & CLOSED != 0 {
                    break 1 + (now & JOINED) as usize;
                }
                std::hint::spin_loop();
            }
        } else {
            threads
        };
        if let Some(SendJob(job)) = job {
            // SAFETY: `run` keeps the closure alive until every worker that
            // joined (this one included) has counted itself done.
            let f = unsafe { &*job };
            if catch_unwind(AssertUnwindSafe(|| f(index + 1, team))).is_err() {
                s.panicked.store(true, Ordering::SeqCst);
            }
        }
        s.done.fetch_add(1, Ordering::Release);
    }
}

/// Pins the calling thread to logical CPU `cpu` (Linux `sched_setaffinity`;
/// an `Unsupported` error elsewhere). An error for a CPU that does not exist
/// or that this process may not use.
pub fn pin_current_thread(cpu: usize) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        // CPU_SETSIZE (1024): the CPUs a `cpu_set_t` can name.
        let size = 8 * std::mem::size_of::<libc::cpu_set_t>();
        if cpu >= size {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("CPU {cpu} is beyond the {size} a CPU set can name"),
            ));
        }
        // SAFETY: `cpu_set_t` is plain data, and all-zero is the empty set;
        // `CPU_SET` sets bit `cpu` inside it (`cpu < size` checked above);
        // `sched_setaffinity(0, ..)` applies to the calling thread and reads
        // exactly `size_of::<cpu_set_t>()` bytes from `set`.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = cpu;
        Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "thread pinning is implemented on Linux only",
        ))
    }
}

/// The logical CPUs the calling thread may run on, ascending (Linux
/// `sched_getaffinity`; an `Unsupported` error elsewhere).
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: as in `pin_current_thread`; `sched_getaffinity` writes at
        // most `size_of::<cpu_set_t>()` bytes into `set`, and `CPU_ISSET`
        // reads bit `c < CPU_SETSIZE` of it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            let size = 8 * std::mem::size_of::<libc::cpu_set_t>();
            Ok((0..size).filter(|&c| libc::CPU_ISSET(c, &set)).collect())
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "CPU affinity is implemented on Linux only",
        ))
    }
}

/// A `&mut [T]` handed out in disjoint blocks to several threads.
struct Blocks<'a, T> {
    ptr: *mut T,
    len: usize,
    block: usize,
    _slice: PhantomData<&'a mut [T]>,
}
// SAFETY: each block is handed to exactly one thread (see `for_each_block`),
// so no element is reached from two threads; `T: Send` moves access.
unsafe impl<T: Send> Sync for Blocks<'_, T> {}

impl<'a, T> Blocks<'a, T> {
    fn new(slice: &'a mut [T], block: usize) -> Self {
        Blocks {
            ptr: slice.as_mut_ptr(),
            len: slice.len(),
            block,
            _slice: PhantomData,
        }
    }
    /// SAFETY: the caller takes each block index at most once while `self` lives.
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, b: usize) -> &'a mut [T] {
        let start = b.saturating_mul(self.block).min(self.len);
        let end = b.saturating_add(1).saturating_mul(self.block).min(self.len);
        // SAFETY: `start..end` lies inside the slice and, by the caller's
        // contract, no other live reference covers it.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), end - start) }
    }
}

/// Per-thread state handed out by thread id.
struct PerThread<'a, S> {
    ptr: *mut S,
    len: usize,
    _slice: PhantomData<&'a mut [S]>,
}
// SAFETY: thread `tid` only touches element `tid`, and thread ids are unique per broadcast.
unsafe impl<S: Send> Sync for PerThread<'_, S> {}

impl<S> PerThread<'_, S> {
    /// SAFETY: at most one live reference per `tid` (one thread per `tid`).
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, tid: usize) -> Option<&mut S> {
        // SAFETY: in bounds when `tid < len`; uniqueness by the caller's contract.
        (tid < self.len).then(|| unsafe { &mut *self.ptr.add(tid) })
    }
}

/// Calls `f(state, b, outs_b)` once for every block `b in 0..n_blocks`, where
/// `outs_b[k]` is block `b` of `outs[k].0` cut into blocks of `outs[k].1`
/// elements (the last block may be shorter or empty), and `state` is the
/// calling thread's element of `states`. With `pool` absent, one thread, or
/// one block, runs sequentially on the caller with `states[0]`. Blocks are
/// taken dynamically, but each is computed by one call with the same inputs,
/// so the results do not depend on the thread count. Does not allocate.
pub fn for_each_block<S: Send, const K: usize>(
    pool: Option<&Pool>,
    states: &mut [S],
    n_blocks: usize,
    outs: [(&mut [f32], usize); K],
    f: impl Fn(&mut S, usize, [&mut [f32]; K]) + Sync,
) {
    assert!(!states.is_empty(), "for_each_block: no per-thread state");
    let threads = pool
        .map_or(1, Pool::threads)
        .min(states.len())
        .min(n_blocks.max(1));
    let blocks = outs.map(|(slice, block)| Blocks::new(slice, block));
    if threads <= 1 {
        let state = &mut states[0];
        for b in 0..n_blocks {
            // SAFETY: sequential, each block index taken once.
            f(
                state,
                b,
                std::array::from_fn(|k| unsafe { blocks[k].get(b) }),
            );
        }
        return;
    }
    let per_thread = PerThread {
        ptr: states.as_mut_ptr(),
        len: states.len(),
        _slice: PhantomData,
    };
    let next = AtomicUsize::new(0);
    let job = |tid: usize, _team: usize| {
        if tid >= threads {
            return;
        }
        // SAFETY: `tid` is unique to this thread within the broadcast.
        let Some(state) = (unsafe { per_thread.get(tid) }) else {
            return;
        };
        loop {
            let b = next.fetch_add(1, Ordering::Relaxed);
            if b >= n_blocks {
                break;
            }
            // SAFETY: the atomic counter hands each block index out once.
            f(
                state,
                b,
                std::array::from_fn(|k| unsafe { blocks[k].get(b) }),
            );
        }
    };
    if let Some(pool) = pool {
        // Blocks are claimed, so a worker that is asleep when the job starts
        // costs no waiting: the threads that are there take its share.
        pool.run(&job, Mode::Offer);
    }
}

/// The threads of one [`run_team`] call: each knows its id and can wait
/// for the others between the steps of a computation whose steps split
/// their work differently (rows for one, columns or heads for the next).
pub struct Team<'a> {
    tid: usize,
    threads: usize,
    barrier: &'a Barrier,
    counters: &'a [AtomicUsize; TEAM_STEPS],
}

/// Steps of one [`run_team`] call that can hand out tasks dynamically
/// ([`Team::claim`]).
pub const TEAM_STEPS: usize = 16;

/// The first of the team's counters that are hand-overs between its threads
/// ([`Team::publish`]) rather than a step's claims ([`Team::claim`]).
pub const TEAM_HANDOVERS: usize = 8;

impl Team<'_> {
    /// This thread's id, `0..threads()`.
    pub fn tid(&self) -> usize {
        self.tid
    }

    /// Number of threads in the team.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The tasks `0..n` this thread runs: `tid, tid + threads, ...`. A fixed
    /// assignment, so that a step needs no shared counter; which thread runs a
    /// task never changes what the task computes.
    pub fn tasks(&self, n: usize) -> impl Iterator<Item = usize> {
        (self.tid..n).step_by(self.threads)
    }

    /// The tasks `0..n` of step `step` (`< TEAM_STEPS`, each step of a call
    /// its own number) this thread runs, claimed one at a time from a shared
    /// counter, so that a thread that finishes early takes more. Which
    /// thread runs a task never changes what the task computes. Every thread
    /// must drain the iterator before the step's barrier.
    pub fn claim(&self, step: usize, n: usize) -> impl Iterator<Item = usize> + '_ {
        let counter = &self.counters[step];
        std::iter::from_fn(move || {
            if self.threads == 1 {
                // No one to share with: a plain count, no atomic traffic.
                let t = counter.load(Ordering::Relaxed);
                counter.store(t + 1, Ordering::Relaxed);
                return (t < n).then_some(t);
            }
            let t = counter.fetch_add(1, Ordering::Relaxed);
            (t < n).then_some(t)
        })
    }

    /// Publishes `value` on the team's hand-over counter `slot` (at least
    /// [`TEAM_HANDOVERS`], below [`TEAM_STEPS`]: the counters of the steps'
    /// claims come first): everything this thread wrote before is visible to
    /// a thread that [`wait_until`](Self::wait_until) sees it. A counter
    /// only grows.
    pub fn publish(&self, slot: usize, value: usize) {
        debug_assert!((TEAM_HANDOVERS..TEAM_STEPS).contains(&slot));
        self.counters[slot].store(value, Ordering::Release);
    }

    /// Waits until hand-over counter `slot` reads at least `value`
    /// ([`publish`](Self::publish)). Panics if another thread of the team
    /// panicked.
    pub fn wait_until(&self, slot: usize, value: usize) {
        self.barrier
            .spin_while(|| self.counters[slot].load(Ordering::Acquire) < value);
    }

    /// Waits until every thread of the team has reached this point (the end
    /// of a step); everything written before it is visible after it.
    /// Panics if another thread of the team panicked.
    pub fn barrier(&self) {
        self.barrier.wait(self.threads);
    }
}

/// A reusable spinning barrier (sense by generation), with a poison flag so
/// that a panicking thread cannot leave the others waiting forever.
struct Barrier {
    arrived: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
}

impl Barrier {
    const fn new() -> Self {
        Barrier {
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
        }
    }

    fn wait(&self, threads: usize) {
        if threads <= 1 {
            return;
        }
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == threads {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::AcqRel);
            return;
        }
        self.spin_while(|| self.generation.load(Ordering::Acquire) == generation);
    }

    /// Spins while `waiting()` (yielding after [`CALLER_SPINS`]); panics if
    /// another thread of the team panicked.
    fn spin_while(&self, waiting: impl Fn() -> bool) {
        let mut spins = 0u32;
        while waiting() {
            if self.poisoned.load(Ordering::Relaxed) {
                panic!("another thread of the team panicked");
            }
            if spins < CALLER_SPINS {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Runs `f(team, state)` on every thread of `pool` (on the caller alone,
/// with `states[0]`, when `pool` is absent or has one thread), each thread
/// with its own element of `states` (at least as many as threads).
/// Returns when all have finished. Does not allocate.
pub fn run_team<S: Send>(
    pool: Option<&Pool>,
    states: &mut [S],
    f: impl Fn(&Team<'_>, &mut S) + Sync,
) {
    assert!(!states.is_empty(), "run_team: no per-thread state");
    let barrier = Barrier::new();
    let counters: [AtomicUsize; TEAM_STEPS] = std::array::from_fn(|_| AtomicUsize::new(0));
    let threads = pool.map_or(1, Pool::threads);
    assert!(
        states.len() >= threads,
        "run_team: {} states for {threads} threads",
        states.len()
    );
    if threads <= 1 {
        let team = Team {
            tid: 0,
            threads: 1,
            barrier: &barrier,
            counters: &counters,
        };
        f(&team, &mut states[0]);
        return;
    }
    let per_thread = PerThread {
        ptr: states.as_mut_ptr(),
        len: states.len(),
        _slice: PhantomData,
    };
    let job = |tid: usize, team_size: usize| {
        // SAFETY: `tid` is unique to this thread within the job.
        let Some(state) = (unsafe { per_thread.get(tid) }) else {
            return;
        };
        let team = Team {
            tid,
            threads: team_size,
            barrier: &barrier,
            counters: &counters,
        };
        if let Err(payload) = catch_unwind(AssertUnwindSafe(|| f(&team, state))) {
            barrier.poisoned.store(true, Ordering::Relaxed);
            std::panic::resume_unwind(payload);
        }
    };
    if let Some(pool) = pool {
        // The team is whoever joins within a few microseconds: a worker
        // asleep after an idle spell does not hold the step up (it joins
        // the next one), and the results are the same with any team.
        pool.run(&job, Mode::Team);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_runs_every_thread_once() {
        for threads in 1..=3 {
            let pool = Pool::new(threads).unwrap();
            for _ in 0..1000 {
                let hits = AtomicUsize::new(0);
                let mask = AtomicUsize::new(0);
                pool.broadcast(&|tid| {
                    hits.fetch_add(1, Ordering::SeqCst);
                    mask.fetch_or(1 << tid, Ordering::SeqCst);
                });
                assert_eq!(hits.load(Ordering::SeqCst), threads);
                assert_eq!(mask.load(Ordering::SeqCst), (1 << threads) - 1);
            }
        }
    }

    #[test]
    fn blocks_cover_the_output_once_with_any_thread_count() {
        for threads in 1..=3 {
            let pool = Pool::new(threads).unwrap();
            let mut out = vec![0f32; 1000];
            let mut other = vec![0f32; 250];
            let mut states = vec![0usize; threads];
            // 1000 elements in blocks of 64 (16 blocks, the last of 40) and 250 in blocks of 16.
            for_each_block(
                Some(&pool),
                &mut states,
                16,
                [(&mut out[..], 64), (&mut other[..], 16)],
                |count, b, [o, p]| {
                    *count += 1;
                    for v in o.iter_mut() {
                        *v += b as f32 + 1.0;
                    }
                    for v in p.iter_mut() {
                        *v += 1.0;
                    }
                },
            );
            for (i, v) in out.iter().enumerate() {
                assert_eq!(*v, (i / 64) as f32 + 1.0);
            }
            assert!(other[..250].iter().all(|&v| v == 1.0));
            assert_eq!(states.iter().sum::<usize>(), 16);
        }
    }

    #[test]
    fn team_steps_see_each_others_writes() {
        for threads in 1..=3 {
            let pool = Pool::new(threads).unwrap();
            let mut states = vec![0usize; threads];
            let cells: Vec<AtomicUsize> = (0..12).map(|_| AtomicUsize::new(0)).collect();
            for _ in 0..200 {
                run_team(Some(&pool), &mut states, |team, count| {
                    // Step 1: each task writes its cell; step 2 reads another's.
                    for t in team.claim(0, 12) {
                        cells[t].store(t + 1, Ordering::Relaxed);
                    }
                    team.barrier();
                    for t in team.tasks(12) {
                        assert_eq!(
                            cells[(t + 5) % 12].load(Ordering::Relaxed),
                            (t + 5) % 12 + 1
                        );
                        *count += 1;
                    }
                    team.barrier();
                    for t in team.tasks(12) {
                        cells[t].store(0, Ordering::Relaxed);
                    }
                });
            }
            assert_eq!(states.iter().sum::<usize>(), 200 * 12);
        }
    }

    #[test]
    fn a_panic_in_a_team_does_not_hang_the_others() {
        let pool = Pool::new(2).unwrap();
        let mut states = [0u8; 2];
        // The worker joins a team only if it is awake within a few
        // microseconds: try until one team had both threads (the worker
        // spins right after each job, so the second try almost always does).
        // Bounded by time, not by a count of tries: on a loaded machine the
        // worker can be off its core for longer than a thousand quick tries.
        let mut panicked = false;
        let start = std::time::Instant::now();
        while start.elapsed() < std::time::Duration::from_secs(20) {
            let r = catch_unwind(AssertUnwindSafe(|| {
                run_team(Some(&pool), &mut states, |team, _| {
                    assert!(team.tid() != 1, "boom");
                    team.barrier();
                })
            }));
            if r.is_err() {
                panicked = true;
                break;
            }
        }
        assert!(panicked, "no team of two formed in 20 s of tries");
        let hits = AtomicUsize::new(0);
        pool.broadcast(&|_| {
            hits.fetch_add(1, Ordering::SeqCst);
        });
        assert_eq!(hits.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn all_the_work_is_done_when_the_worker_is_asleep() {
        // After an idle spell the worker sleeps; blocks and team tasks it
        // does not join in time are taken by the caller, each exactly once.
        let pool = Pool::new(2).unwrap();
        for round in 0..6 {
            std::thread::sleep(std::time::Duration::from_millis(if round % 2 == 0 {
                30
            } else {
                0
            }));
            let mut out = vec![0f32; 640];
            let mut states = vec![0usize; 2];
            for_each_block(
                Some(&pool),
                &mut states,
                10,
                [(&mut out[..], 64)],
                |count, b, [o]| {
                    *count += 1;
                    o.fill(b as f32 + 1.0);
                },
            );
            assert_eq!(states.iter().sum::<usize>(), 10);
            assert!(out
                .iter()
                .enumerate()
                .all(|(i, &v)| v == (i / 64) as f32 + 1.0));
            std::thread::sleep(std::time::Duration::from_millis(if round % 2 == 0 {
                30
            } else {
                0
            }));
            let hits: Vec<AtomicUsize> = (0..12).map(|_| AtomicUsize::new(0)).collect();
            run_team(Some(&pool), &mut states, |team, _| {
                for t in team.claim(0, 12) {
                    hits[t].fetch_add(1, Ordering::SeqCst);
                }
                team.barrier();
                for t in team.tasks(12) {
                    hits[t].fetch_add(1, Ordering::SeqCst);
                }
            });
            assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 2));
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn workers_pin_to_the_cpus_asked_or_the_pool_fails_clearly() {
        let allowed = allowed_cpus().unwrap();
        assert!(!allowed.is_empty());
        // Every worker on an allowed CPU: the pool works.
        let cpus: Vec<usize> = (0..3).map(|i| allowed[i % allowed.len()]).collect();
        let pool = Pool::new_pinned(&cpus).unwrap();
        let hits = AtomicUsize::new(0);
        pool.broadcast(&|_| {
            hits.fetch_add(1, Ordering::SeqCst);
        });
        assert_eq!(hits.load(Ordering::SeqCst), 3);
        drop(pool);
        // A CPU that cannot exist: a clear error, no hang.
        let err = Pool::new_pinned(&[allowed[0], 5000]).unwrap_err();
        assert!(err.to_string().contains("CPU 5000"), "{err}");
        assert!(Pool::new_pinned(&[]).is_err());
    }

    #[test]
    fn a_panicking_job_propagates_and_the_pool_survives() {
        let pool = Pool::new(2).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.broadcast(&|tid| assert!(tid != 1, "boom"))
        }));
        assert!(r.is_err());
        let hits = AtomicUsize::new(0);
        pool.broadcast(&|_| {
            hits.fetch_add(1, Ordering::SeqCst);
        });
        assert_eq!(hits.load(Ordering::SeqCst), 2);
    }
}
