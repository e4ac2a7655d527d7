//! Stopping a run: SIGINT and SIGTERM finish the chunk in flight, and a
//! watchdog bounds how long that may take.

use super::*;

pub(super) static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub(super) extern "C" fn on_signal(_: libc::c_int) {
    // A second signal ends the process at once.
    if INTERRUPTED.swap(true, std::sync::atomic::Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(130) };
    }
}

/// SIGINT and SIGTERM finish the chunk in flight, then stop the run.
pub fn install_interrupt_handler() {
    #[cfg(unix)]
    // SAFETY: the handler only touches an atomic (and _exit), both async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

pub(super) fn interrupted() -> bool {
    INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst)
}

/// How long a stop (SIGINT, SIGTERM) waits for the chunk in flight before
/// the process ends without it: 5 s, or SCARA_MC_STOP_GRACE_S.
pub(super) fn stop_grace() -> Duration {
    let s = std::env::var("SCARA_MC_STOP_GRACE_S").ok().and_then(|s| s.parse::<f64>().ok());
    Duration::from_secs_f64(s.unwrap_or(5.0).max(0.0))
}

/// Bounds a stop: once SIGINT or SIGTERM has waited [`stop_grace`] for the
/// run to stop by itself at a chunk's end, this ends the process (exit
/// 130), dropping the chunk in flight. Its part is not in the manifest, so
/// the folder is left as a kill -9 leaves it, which a resume continues
/// (tests/resume.rs); however long a chunk takes, a stop takes seconds.
pub(super) struct StopWatch {
    done: Arc<AtomicBool>,
}

impl StopWatch {
    pub(super) fn start(message: String) -> StopWatch {
        let done = Arc::new(AtomicBool::new(false));
        let seen = done.clone();
        let grace = stop_grace();
        std::thread::spawn(move || {
            let mut since: Option<Instant> = None;
            while !seen.load(Ordering::SeqCst) {
                if interrupted() {
                    let t = *since.get_or_insert_with(Instant::now);
                    if t.elapsed() >= grace {
                        eprintln!("{message}");
                        // SAFETY: ends the process; the folder is as a kill leaves it, by design.
                        unsafe { libc::_exit(130) };
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        StopWatch { done }
    }
}

impl Drop for StopWatch {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
    }
}
