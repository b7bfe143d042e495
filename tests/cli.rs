//! The binary's contract: clear one-line errors and a non-zero exit code for bad input.

use std::process::Command;

fn tg() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
}

#[test]
fn info_names_the_adapter() {
    let out = tg().arg("info").output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        s.contains("chosen:") && s.contains("max_storage_buffer_binding_size"),
        "{s}"
    );
}

#[test]
fn bad_adapter_choice_exits_nonzero_with_a_message() {
    let out = tg().args(["--adapter", "bogus", "info"]).output().unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("error:") && e.contains("bogus"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn bad_tiles_exit_nonzero() {
    let out = tg()
        .args(["bench", "matmul", "--tiles", "1,2"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tiles"));
}

/// With XDG_RUNTIME_DIR unset and TMPDIR naming a directory that does not exist, the binary creates nothing there
/// (it used to `create_dir_all` the missing TMPDIR and its parents).
#[test]
fn a_missing_tmpdir_is_never_created() {
    let base = std::env::temp_dir().join(format!("tg_gpu_cli_tmpdir_{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let missing = base.join("not").join("there");
    let out = tg()
        .args(["convert", "/nonexistent.pth", "/nonexistent.safetensors"])
        .env_remove("XDG_RUNTIME_DIR")
        .env("TMPDIR", &missing)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        !base.join("not").exists(),
        "the binary created {}",
        missing.display()
    );
    std::fs::remove_dir_all(&base).ok();
}
