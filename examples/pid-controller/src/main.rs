//! `pid-controller RIG [--rig-id ID] [--set KEY=VALUE]... [--out DIR] [--lockstep]`: the PID of
//! `lib.rs` as the rig's controller (`[controller] law = "external"`).

fn main() -> std::process::ExitCode {
    eha_sdk::main(|rig| Ok(eha_example_pid::Pid::new(rig)))
}
