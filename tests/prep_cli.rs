//! fv-prep's command line: every argument error is one line `fv-prep: …` with exit code 2, before any
//! input is opened; `--help` shows examples.

use std::process::Command;

fn fv_prep(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_fv-prep")).args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn help_has_examples() {
    let (code, out, _) = fv_prep(&["--help"]);
    assert_eq!(code, 0);
    assert!(out.contains("Examples") && out.contains("--raw-dims") && out.contains("--mem"), "{out}");
}

#[test]
fn usage_errors_are_one_line_exit_2() {
    let cases: &[(&[&str], &str)] = &[
        (&["in.raw"], "--output"),
        (&["in.raw", "-o", "x.fvs", "--window", "bogus"], "--window"),
        (&["in.raw", "-o", "x.fvs", "--raw-dtype", "u16"], "--raw-dims"),
        (&["in.raw", "-o", "x.fvs", "--raw-dims", "1,2", "--raw-dtype", "u8"], "--raw-dims"),
        (&["in.raw", "-o", "x.fvs", "--raw-dims", "4,4,0", "--raw-dtype", "u8"], "positive"),
        (&["in.raw", "-o", "x.fvs", "--raw-dims", "4,4,4"], "--raw-dtype"),
        (&["in.raw", "-o", "x.fvs", "--raw-dims", "4,4,4", "--raw-dtype", "u12"], "--raw-dtype"),
        (
            &["in.raw", "-o", "x.fvs", "--raw-dims", "4,4,4", "--raw-dtype", "u8", "--raw-endian", "middle"],
            "--raw-endian",
        ),
        (
            &["in.raw", "-o", "x.fvs", "--raw-dims", "4,4,4", "--raw-dtype", "u8", "--raw-spacing", "1,0,1"],
            "--raw-spacing",
        ),
        (&["in.raw", "-o", "x.fvs", "--mem", "0"], "size"),
        (&["in.raw", "-o", "x.fvs", "--mem", "lots"], "size"),
        (&["in.raw", "-o", "x.fvs", "--compress", "30"], "--compress"),
        (&["in.raw", "-o", "x.fvs", "--nonfinite", "maybe"], "--nonfinite"),
        (&["in.raw", "-o", "x.fvs", "--scratch", "/nonexistent/dir"], "--scratch"),
        (&["in.raw", "-o", "x.fvs", "--border=-1"], "--border"),
        (&["in.raw", "-o", "x.fvs", "--threads", "x"], "--threads"),
    ];
    for (args, want) in cases {
        let (code, _, err) = fv_prep(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.starts_with("fv-prep: ") && err.trim_end().lines().count() == 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: expected '{want}' in {err}");
    }
}
