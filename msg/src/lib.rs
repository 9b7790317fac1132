//! `eha-msg`: the fixed-layout samples that stages exchange (ARCHITECTURE.md, "Processes and
//! data flow"), the stage names, and the two slots a stage plugs into: the station's
//! [`Backend`] (hardware or its model) and the controller's [`Controller`].
//!
//! Every message is declared once through the `message!` macro, which also yields its field
//! list: the layout fingerprint, the recorder's columns (`topic.field`) and the CSV header all
//! come from that one list, so a field added here shows up everywhere with the same name.
//!
//! Nothing here knows the bus: built without the `iceoryx2` feature (a control law's tests),
//! the samples are plain `#[repr(C)]` structs; the bus crate turns the feature on, which
//! derives iceoryx2's `ZeroCopySend` with each type's name.

#[macro_use]
mod layout;
mod backend;
mod channels;
mod controller;
mod samples;
mod stage;
#[cfg(test)]
mod tests;

pub use backend::{Backend, Reading};
pub use channels::*;
pub use controller::Controller;
pub use layout::*;
pub use samples::*;
pub use stage::Stage;
