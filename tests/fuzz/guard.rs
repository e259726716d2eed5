//! The guards of a fuzz case: an allocator that aborts on any single allocation over
//! 1 GiB (or a live heap over 4 GiB), a watchdog that aborts a case running longer than
//! its time bound, and a quiet panic hook that keeps the first panic message of a case.
//! The aborts print one line naming the target, the seed and the case, which the
//! driver reads from the child process's stderr.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The largest single allocation allowed: above it is an unbounded allocation.
pub const MAX_ALLOCATION: usize = 1 << 30;
/// The largest live heap allowed (many smaller allocations that add up).
pub const MAX_LIVE: usize = 4 << 30;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static DYING: AtomicBool = AtomicBool::new(false);
/// The target running.
static TARGET: Mutex<&'static str> = Mutex::new("none");
static SEED: AtomicU64 = AtomicU64::new(0);
static CASE: AtomicU64 = AtomicU64::new(0);
/// Milliseconds since `EPOCH` at which the running case started; 0 when idle.
static CASE_STARTED_MS: AtomicU64 = AtomicU64::new(0);
static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
static PANIC: Mutex<Option<String>> = Mutex::new(None);

/// A fixed-size line written without allocating (the allocator itself uses it).
struct Line {
    buf: [u8; 512],
    len: usize,
}

impl Line {
    fn new() -> Self {
        Line { buf: [0; 512], len: 0 }
    }

    fn text(&mut self, s: &str) -> &mut Self {
        for &b in s.as_bytes() {
            if self.len < self.buf.len() {
                self.buf[self.len] = b;
                self.len += 1;
            }
        }
        self
    }

    fn num(&mut self, mut n: u64) -> &mut Self {
        let mut digits = [0u8; 20];
        let mut i = digits.len();
        loop {
            i -= 1;
            digits[i] = b'0' + (n % 10) as u8;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        for &d in &digits[i..] {
            if self.len < self.buf.len() {
                self.buf[self.len] = d;
                self.len += 1;
            }
        }
        self
    }

    /// " in target T, seed S, case C".
    fn context(&mut self) -> &mut Self {
        self.text(" in target ");
        // try_lock: the allocation may happen while the name is being set.
        match TARGET.try_lock() {
            Ok(name) => {
                let name: &'static str = *name;
                self.text(name);
            }
            Err(_) => {
                self.text("?");
            }
        }
        self.text(", seed ")
            .num(SEED.load(Ordering::Relaxed))
            .text(", case ")
            .num(CASE.load(Ordering::Relaxed))
    }

    fn die(&mut self) -> ! {
        self.text("\n");
        let _ = std::io::stderr().write_all(&self.buf[..self.len]);
        std::process::abort()
    }
}

fn check(size: usize) {
    if DYING.load(Ordering::Relaxed) {
        return;
    }
    let live = LIVE.load(Ordering::Relaxed);
    if size > MAX_ALLOCATION || live.saturating_add(size) > MAX_LIVE {
        DYING.store(true, Ordering::Relaxed);
        let mut line = Line::new();
        if size > MAX_ALLOCATION {
            line.text("fuzz-guard: allocation of ")
                .num(size as u64)
                .text(" bytes (over 1 GiB)");
        } else {
            line.text("fuzz-guard: live heap would reach ")
                .num(live.saturating_add(size) as u64)
                .text(" bytes (over 4 GiB)");
        }
        line.context();
        // The allocation's callers: the guard is off now (DYING), so capturing may allocate.
        let trace = callers(&std::backtrace::Backtrace::force_capture().to_string());
        line.text(" [at ").text(&trace).text("]: aborting").die();
    }
}

/// The first few frames of a backtrace outside the standard library and this harness's
/// guard: where a panic or an allocation came from, on one line.
pub fn callers(trace: &str) -> String {
    let skip = [
        "std::",
        "core::",
        "alloc::",
        "<alloc::",
        "<core::",
        "<std::",
        "__rust",
        "rust_begin_unwind",
        "fuzz::guard::",
        "<fuzz::guard::",
        "backtrace",
        "__libc",
        "_start",
        "test::",
    ];
    let frames: Vec<String> = trace
        .lines()
        .filter_map(|l| {
            let l = l.trim_start();
            let (n, name) = l.split_once(": ")?;
            n.parse::<u32>().ok()?;
            Some(name.trim().to_string())
        })
        .filter(|name| !skip.iter().any(|s| name.starts_with(s)))
        .map(|name| match name.rfind("::h") {
            Some(i) if name.len() - i == 19 => name[..i].to_string(),
            _ => name,
        })
        .take(4)
        .collect();
    if frames.is_empty() {
        "?".into()
    } else {
        frames.join(" < ")
    }
}

/// The allocator of the fuzz test binary: the system allocator with the limits above.
pub struct Guard;

unsafe impl GlobalAlloc for Guard {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        // SAFETY: forwarded as is.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        // SAFETY: forwarded as is.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: forwarded as is.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() {
            check(new_size - layout.size());
            if new_size > MAX_ALLOCATION {
                check(new_size);
            }
        }
        // SAFETY: forwarded as is.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
            LIVE.fetch_add(new_size, Ordering::Relaxed);
        }
        p
    }
}

fn now_ms() -> u64 {
    EPOCH.get_or_init(Instant::now).elapsed().as_millis() as u64 + 1
}

/// Marks the start of a case (for the guard messages and the watchdog).
pub fn begin_case(target: &'static str, seed: u64, case: u64) {
    *TARGET.lock().unwrap_or_else(|e| e.into_inner()) = target;
    SEED.store(seed, Ordering::Relaxed);
    CASE.store(case, Ordering::Relaxed);
    *PANIC.lock().unwrap_or_else(|e| e.into_inner()) = None;
    CASE_STARTED_MS.store(now_ms(), Ordering::Relaxed);
}

/// Marks the end of a case; returns the first panic message seen during it.
pub fn end_case() -> Option<String> {
    CASE_STARTED_MS.store(0, Ordering::Relaxed);
    PANIC.lock().unwrap_or_else(|e| e.into_inner()).take()
}

/// A panic hook that prints nothing and keeps the first message of the case (panics of
/// the pipeline's threads included).
pub fn install_quiet_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(non-string payload)".into());
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let from = callers(&std::backtrace::Backtrace::force_capture().to_string());
        let mut slot = PANIC.lock().unwrap_or_else(|e| e.into_inner());
        if slot.is_none() {
            *slot = Some(format!("{msg}{at} [in {from}]"));
        }
    }));
}

/// Starts the thread that aborts the process when a case runs longer than `limit`.
pub fn start_watchdog(limit: Duration) {
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(Duration::from_millis(100));
            let started = CASE_STARTED_MS.load(Ordering::Relaxed);
            if started != 0 && now_ms().saturating_sub(started) > limit.as_millis() as u64 {
                DYING.store(true, Ordering::Relaxed);
                Line::new()
                    .text("fuzz-guard: case still running after ")
                    .num(limit.as_secs())
                    .text(" s (hang)")
                    .context()
                    .text(": aborting")
                    .die();
            }
        }
    });
}
