//! Issue 20 class 5, litter and races, against the built binary and `outputs`: a turntable stopped by SIGTERM or
//! SIGINT leaves no temporary file or directory and no partial set, and exits 143 / 130; two writers of one output
//! set give one complete set from the winner and a clear refusal for the other, which writes nothing; what a
//! SIGKILL leaves is removed by the next run; no directory is created in TMPDIR and no Mesa runtime-dir error is
//! printed when XDG_RUNTIME_DIR is unset.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use tg_gpu::outputs::{reap_stale, OutputPlan, ScratchDir};

const SCENE: &str = "tests/data/render/tgs_subset4096.ply";

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_litter_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Everything in `dir`, hidden entries included, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A CPU turntable of `frames` 96² frames to `out` (about 0.1 s a frame here): long enough to be interrupted.
fn turntable(out: &Path, frames: usize, background: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
        .args([
            "render",
            SCENE,
            "--tgs-layout",
            "--cpu",
            "--width",
            "96",
            "--height",
            "96",
            "--background",
            background,
            "--turntable",
            &frames.to_string(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait until some entry of `dir` holds at least `n` files (the run is mid-way through its frames).
fn wait_for_staged(dir: &Path, n: usize, child: &mut Child) {
    let t = Instant::now();
    loop {
        let staged = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| std::fs::read_dir(e.path()).map(|r| r.count()).unwrap_or(0))
            .max()
            .unwrap_or(0);
        // Before the fix the temps sit in `dir` itself.
        let loose = entries(dir).iter().filter(|e| e.ends_with(".tmp")).count();
        if staged >= n || loose >= n {
            return;
        }
        if let Ok(Some(st)) = child.try_wait() {
            panic!("the turntable ended ({st}) before {n} frames were staged");
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "nothing staged in 60 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
}

#[test]
fn sigterm_and_sigint_mid_turntable_leave_nothing() {
    for (sig, code) in [(libc::SIGTERM, 143), (libc::SIGINT, 130)] {
        let d = tmp(&format!("sig{sig}"));
        let mut child = turntable(&d.join("view.png"), 300, "white");
        wait_for_staged(&d, 3, &mut child);
        signal(&child, sig);
        let out = child.wait_with_output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(code),
            "signal {sig}: {:?}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(
            entries(&d),
            Vec::<String>::new(),
            "signal {sig} left files behind"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// The first pixel of each frame `view_<k>.png`, k < n.
fn corner_pixels(d: &Path, n: usize) -> Vec<[u8; 3]> {
    (0..n)
        .map(|k| {
            let p = d.join(format!("view_{k:03}.png"));
            let img = image::open(&p)
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
                .to_rgb8();
            img.get_pixel(0, 0).0
        })
        .collect()
}

/// Every frame's corner shows background `level` (255 white, 0 black): the frames are one writer's. A faint
/// Gaussian's tail reaches the corner in some views, so within 64 levels, far from the other writer's 255 apart.
fn assert_background(d: &Path, n: usize, level: u8) {
    let px = corner_pixels(d, n);
    assert!(
        px.iter().flatten().all(|c| c.abs_diff(level) < 64),
        "frames from both writers: {px:?}"
    );
}

fn expected_frames(n: usize) -> Vec<String> {
    (0..n).map(|k| format!("view_{k:03}.png")).collect()
}

#[test]
fn second_writer_of_one_output_set_is_refused_and_writes_nothing() {
    let n = 40;
    // The second writer starts once the first is mid-way.
    let d = tmp("two_writers");
    let out = d.join("view.png");
    let mut a = turntable(&out, n, "white");
    wait_for_staged(&d, 2, &mut a);
    let b = turntable(&out, n, "black").wait_with_output().unwrap();
    let eb = String::from_utf8_lossy(&b.stderr);
    assert_eq!(b.status.code(), Some(1), "second writer: {eb}");
    assert!(
        eb.contains("another tg-gpu process")
            && eb.contains("view_000.png")
            && !eb.contains("panicked"),
        "{eb}"
    );
    let a = a.wait_with_output().unwrap();
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert_eq!(entries(&d), expected_frames(n));
    // Every frame is the winner's: its white background.
    assert_background(&d, n, 255);
    let _ = std::fs::remove_dir_all(&d);

    // Started together: exactly one wins, with a complete set of its own frames.
    let d = tmp("two_writers_together");
    let out = d.join("view.png");
    let (a, b) = (turntable(&out, n, "white"), turntable(&out, n, "black"));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(
        a.status.success() != b.status.success(),
        "exactly one writer must win: {:?} {:?}\n{}\n{}",
        a.status,
        b.status,
        String::from_utf8_lossy(&a.stderr),
        String::from_utf8_lossy(&b.stderr)
    );
    let (loser, colour) = if a.status.success() {
        (&b, 255)
    } else {
        (&a, 0)
    };
    assert!(String::from_utf8_lossy(&loser.stderr).contains("another tg-gpu process"));
    assert_eq!(entries(&d), expected_frames(n));
    assert_background(&d, n, colour);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn what_a_sigkill_leaves_is_removed_by_the_next_run() {
    let d = tmp("sigkill");
    let out = d.join("view.png");
    // Reaped by a run writing another output set in the same directory.
    let mut child = turntable(&out, 300, "white");
    wait_for_staged(&d, 3, &mut child);
    signal(&child, libc::SIGKILL);
    child.wait().unwrap();
    assert!(!entries(&d).is_empty(), "a SIGKILL cannot clean up");
    let o = turntable(&d.join("other.png"), 1, "white")
        .wait_with_output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(entries(&d), vec!["other_000.png".to_string()]);
    // Reclaimed by a run writing the same set.
    let mut child = turntable(&out, 300, "white");
    wait_for_staged(&d, 3, &mut child);
    signal(&child, libc::SIGKILL);
    child.wait().unwrap();
    let o = turntable(&out, 3, "white").wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut want = expected_frames(3);
    want.insert(0, "other_000.png".into());
    assert_eq!(entries(&d), want);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn plans_in_one_process_claim_sets_and_clean_up() {
    let d = tmp("plans");
    let (x, y) = (d.join("x.json"), d.join("y.png"));
    let mut a = OutputPlan::new();
    a.output("--out", &x).output("--png", &y);
    a.check().unwrap();
    // One staging directory for the whole set, nothing else.
    assert_eq!(entries(&d).len(), 1, "{:?}", entries(&d));
    let mut b = OutputPlan::new();
    b.output("--out", &x);
    let e = b.check().unwrap_err().to_string();
    assert!(
        e.contains("another tg-gpu process") && e.contains("x.json"),
        "{e}"
    );
    drop(b);
    a.put(&x, b"{}").unwrap();
    a.put(&y, b"png").unwrap();
    assert!(
        !x.exists() && !y.exists(),
        "nothing is visible before commit"
    );
    a.commit().unwrap();
    assert_eq!(entries(&d), vec!["x.json".to_string(), "y.png".to_string()]);
    assert_eq!(std::fs::read(&x).unwrap(), b"{}");
    // An uncommitted plan removes its staging directory and what it staged.
    let z = d.join("z.json");
    let mut c = OutputPlan::new();
    c.output("--out", &z);
    c.put(&z, b"partial").unwrap();
    drop(c);
    assert_eq!(entries(&d), vec!["x.json".to_string(), "y.png".to_string()]);
    // Once the first plan is done, the set can be written again.
    let mut b = OutputPlan::new();
    b.output("--out", &x);
    b.put(&x, b"[]").unwrap();
    b.commit().unwrap();
    assert_eq!(std::fs::read(&x).unwrap(), b"[]");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn scratch_dirs_are_removed_and_stale_ones_reaped() {
    let d = tmp("scratch");
    let s = ScratchDir::create(&d, "bench").unwrap();
    std::fs::write(s.path().join("w.safetensors"), b"x").unwrap();
    let live = s.path().to_path_buf();
    // What a killed process leaves: a staging directory whose owner lock nobody holds.
    let dead = d.join(".bench-1.tg-gpu-staging");
    std::fs::create_dir(&dead).unwrap();
    std::fs::write(dead.join("owner"), b"1").unwrap();
    std::fs::write(dead.join("0.part"), vec![0u8; 1024]).unwrap();
    reap_stale(&d);
    assert!(!dead.exists(), "a stale staging directory survived");
    assert!(live.is_dir(), "a live one was reaped");
    // Not ours to touch: anything not named as a staging directory.
    std::fs::create_dir(d.join(".bench-2.staging")).unwrap();
    reap_stale(&d);
    assert!(d.join(".bench-2.staging").is_dir());
    drop(s);
    assert!(!live.exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn no_runtime_dir_is_created_and_no_mesa_error_is_printed() {
    let d = tmp("xdg");
    let missing = d.join("missing");
    for tmpdir in [d.as_path(), missing.as_path()] {
        let o = Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
            .arg("info")
            .env_remove("XDG_RUNTIME_DIR")
            .env_remove("WAYLAND_DISPLAY")
            .env("TMPDIR", tmpdir)
            .output()
            .unwrap();
        let msg = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(o.status.success(), "{msg}");
        assert!(!msg.contains("XDG_RUNTIME_DIR"), "{msg}");
        assert!(msg.contains("chosen:"), "{msg}");
        assert_eq!(
            entries(&d),
            Vec::<String>::new(),
            "TMPDIR={}",
            tmpdir.display()
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
