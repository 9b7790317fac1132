//! The example takes the arguments of `eha controller` (eha-sdk's `Args`), and refuses bad
//! input with one line and exit code 2. (Its run on the rig is tested in the workspace's
//! tests/sdk.rs.)

use std::process::Command;

#[test]
fn it_takes_the_arguments_of_eha_controller() {
    let o = Command::new(env!("CARGO_BIN_EXE_pid-controller"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for flag in ["--set", "--rig-id", "--lockstep", "--out"] {
        assert!(help.contains(flag), "{flag} missing from:\n{help}");
    }
}

#[test]
fn a_missing_rig_file_is_one_line_and_exit_2() {
    let o = Command::new(env!("CARGO_BIN_EXE_pid-controller"))
        .arg("/nonexistent/rig.toml")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("/nonexistent/rig.toml"), "{err}");
}
