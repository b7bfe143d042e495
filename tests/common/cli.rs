//! Running the built `tg-gpu` binary from a test: its exit and everything it printed.

use std::path::Path;
use std::process::Command;

/// Run the binary with `args`; (exit code, None when killed by a signal; stdout + stderr).
pub fn tg_code(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

/// Run the binary with `args`; (exit status 0, stdout + stderr).
pub fn tg_ok(args: &[&str]) -> (bool, String) {
    let (code, msg) = tg_code(args);
    (code == Some(0), msg)
}

/// A path as a command-line argument (the tests' paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The contract for a bad input: a clean failure (an exit code, not 0 and not a panic's 101, no "panicked") whose
/// message names every one of `names`, no file among `outputs`, every one of `inputs` unchanged; the message.
pub fn fails(args: &[&str], names: &[&str], outputs: &[&Path], inputs: &[&Path]) -> String {
    let before: Vec<Option<Vec<u8>>> = inputs.iter().map(|p| std::fs::read(p).ok()).collect();
    let (code, msg) = tg_code(args);
    assert!(
        code.is_some() && code != Some(0) && code != Some(101),
        "{args:?}: exit {code:?}\n{msg}"
    );
    assert!(!msg.contains("panicked"), "{args:?}: {msg}");
    for n in names {
        assert!(
            msg.contains(n),
            "{args:?}: message does not name `{n}`:\n{msg}"
        );
    }
    for o in outputs {
        assert!(!o.exists(), "{args:?}: left {}", o.display());
    }
    for (p, b) in inputs.iter().zip(before) {
        assert_eq!(
            std::fs::read(p).ok(),
            b,
            "{args:?}: input {} changed",
            p.display()
        );
    }
    msg
}
