//! The stages of a rig: one name for each, in rig files (`[process.<stage>]`), on the bus, in
//! `eha status`, in reports and in the logs.

/// A stage of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    /// The emulator station (`eha plant`).
    Plant,
    /// The hardware station (`eha io`).
    Io,
    /// The emulator playing the DAQ board of an io station (`eha plant --daq`).
    Daq,
    Controller,
    Recorder,
    Viewer,
    /// A program of the user's that watches the rig (`[stage.<name>]` of the rig file): an
    /// estimator, a logger, a safety monitor.
    Observer,
    /// The rig's topics, status and tuning over Zenoh for other machines (`eha bridge`).
    Bridge,
}

impl Stage {
    /// Every stage, in the order of their codes.
    pub const ALL: [Stage; 8] = [
        Stage::Plant,
        Stage::Io,
        Stage::Daq,
        Stage::Controller,
        Stage::Recorder,
        Stage::Viewer,
        Stage::Observer,
        Stage::Bridge,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Plant => "plant",
            Stage::Io => "io",
            Stage::Daq => "daq",
            Stage::Controller => "controller",
            Stage::Recorder => "recorder",
            Stage::Viewer => "viewer",
            Stage::Observer => "observer",
            Stage::Bridge => "bridge",
        }
    }

    /// The built-in stage of this name (an observer has a name of its own, from the rig file).
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL
            .into_iter()
            .find(|s| *s != Stage::Observer && s.name() == name)
    }

    /// The stage's code in [`StageSample::stage`](crate::StageSample::stage).
    pub fn code(self) -> u32 {
        self as u32
    }

    pub fn from_code(code: u32) -> Option<Stage> {
        Stage::ALL.get(code as usize).copied()
    }

    /// The stages that own the clock and the valve.
    pub fn is_station(self) -> bool {
        matches!(self, Stage::Plant | Stage::Io)
    }

    /// `plant, io, daq, …`: the built-in stages' names, for messages that list them.
    pub fn names() -> String {
        Stage::ALL
            .iter()
            .filter(|s| **s != Stage::Observer)
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_codes_go_both_ways() {
        for s in Stage::ALL {
            assert_eq!(Stage::from_code(s.code()), Some(s));
        }
        for s in Stage::ALL.iter().filter(|s| **s != Stage::Observer) {
            assert_eq!(Stage::from_name(s.name()), Some(*s));
        }
        assert_eq!(Stage::from_name("observer"), None);
        assert!(!Stage::names().contains("observer"));
        assert!(Stage::names().contains("bridge"));
        assert_eq!(Stage::from_name("estimator"), None);
        assert_eq!(Stage::from_code(8), None);
    }
}
