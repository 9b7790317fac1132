//! How a command ends: a user error exits 2 with one line, a failure of the rig exits 1.

pub enum Failure {
    /// Bad flags, a missing or malformed rig file, a value out of range.
    Usage(String),
    /// Something broke while running.
    Runtime(anyhow::Error),
    /// The run completed but something in it failed (a stage died, the station tripped).
    Failed(String),
}

impl Failure {
    /// Prints the one-line reason and returns the exit code.
    pub fn report(&self) -> i32 {
        match self {
            Failure::Usage(m) => {
                eprintln!("eha: {m}");
                2
            }
            Failure::Runtime(e) => {
                eprintln!("eha: {e:#}");
                1
            }
            Failure::Failed(m) => {
                eprintln!("eha: {m}");
                1
            }
        }
    }
}
