//! `eha-model`: the physics of a servovalve-driven cylinder (symmetric or single-rod), with no I/O.
//!
//! - [`params`]: actuator, valve rating and load parameters (docs/physics.md §6) with validation;
//! - [`valve`]: saturation, spool dynamics and orifice flows (Eq 4 and its per-land form);
//! - [`friction`]: Eq 16 (corrected), its smooth form Eqs 17-18 with dF̂/dv, LuGre with memory;
//! - [`plant`]: the three- and four-state hydraulics (Eqs 1-7) stepped under a zero-order hold;
//! - [`integrate`]: fixed-step RK4, and [`stability`]: the substeps it needs;
//! - [`sensors`]: offsets, seeded Gaussian noise and quantization per channel.

pub mod friction;
pub mod integrate;
pub mod params;
pub mod plant;
pub mod sensors;
pub mod stability;
pub mod valve;

pub use friction::{FrictionLaw, FrictionSets, LugreParams, PlantFriction, StribeckSet};
pub use params::{ActuatorParams, LoadParams, LoadSamples, ParamError, ValveRating};
pub use plant::{HydraulicModel, Plant, PlantConfig, PlantState, TrueState};
pub use sensors::{Channel, Measurement, SensorConfig};
pub use valve::{SpoolModel, ValveDynamics};
