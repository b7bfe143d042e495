//! SIGINT, SIGTERM and SIGHUP end the process cleanly: the staged outputs and scratch files it registered are
//! removed (`tg_gpu::outputs::abandon_staged`) and it exits with 128 + the signal's number (130, 143, 129).
//!
//! The signals are blocked in every thread (set first thing in `main`, before any thread exists, so every thread
//! started later — wgpu's, Mesa's — inherits the mask) and taken by one thread in `sigwait`. That thread runs
//! ordinary code, not an asynchronous handler, so it may lock and remove directories; a minimal `libc` sigwait
//! instead of the signal-hook or ctrlc crates because it needs no handler at all and no new dependency.

/// Block the signals and start the thread that handles them. Call before any other thread starts.
pub fn install() {
    #[cfg(unix)]
    {
        // SAFETY: plain libc calls on a local, initialised signal set; no handler is installed.
        let set = unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            for s in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
                libc::sigaddset(&mut set, s);
            }
            if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
                return;
            }
            set
        };
        let spawned = std::thread::Builder::new()
            .name("tg-gpu-signals".into())
            .spawn(move || loop {
                let mut sig: libc::c_int = 0;
                // SAFETY: `set` is a valid signal set and `sig` a valid out-pointer.
                if unsafe { libc::sigwait(&set, &mut sig) } == 0 {
                    tg_gpu::outputs::abandon_staged();
                    // Skip atexit handlers and destructors: other threads may be mid-way through the device.
                    // SAFETY: _exit has no preconditions.
                    unsafe { libc::_exit(128 + sig) };
                }
            });
        if spawned.is_err() {
            // No handling thread: restore the default actions rather than ignore the signals.
            // SAFETY: as above.
            unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) };
        }
    }
}
