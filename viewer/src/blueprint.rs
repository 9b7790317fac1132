//! The layout of the live view: four rows that read at a glance, top to bottom: tracking
//! (with the controller's own channels), actuator, friction, timing (with the station's log).

use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, TextLogView, TimeSeriesView, Vertical,
};

fn series(name: &str, entities: &[&str]) -> ContainerLike {
    TimeSeriesView::new(name)
        .with_contents(entities.iter().map(|e| format!("/{e}")))
        .into()
}

fn row(name: &str, views: Vec<ContainerLike>) -> ContainerLike {
    Horizontal::new(views).with_name(name).into()
}

pub fn live() -> Blueprint {
    Blueprint::new(Vertical::new([
        row(
            "Tracking",
            vec![
                series(
                    "Position x and reference x_d (m)",
                    &["tracking/x", "tracking/x_d"],
                ),
                series("Tracking error e (m)", &["tracking/e"]),
                // The controller's own channels (`telemetry.<name>` in the log), if it has any.
                series("Controller's own channels", &["telemetry/**"]),
            ],
        ),
        row(
            "Actuator",
            vec![
                series(
                    "Valve current i_v (A) and saturation",
                    &["actuator/i_v", "actuator/saturated"],
                ),
                series(
                    "Pressures (Pa)",
                    &["actuator/p_b", "actuator/p_t", "actuator/p_l"],
                ),
            ],
        ),
        row(
            "Friction",
            vec![
                series(
                    "Friction: estimate vs truth (N)",
                    &["friction/f_hat", "friction/f_friction"],
                ),
                series(
                    "Velocity: estimate vs truth (m/s)",
                    &["friction/v_hat", "friction/v"],
                ),
            ],
        ),
        row(
            "Timing",
            vec![
                series(
                    "Loop timing (s)",
                    &[
                        "timing/compute_s",
                        "timing/rtt_p50_s",
                        "timing/rtt_p99_s",
                        "timing/rtt_max_s",
                    ],
                ),
                series(
                    "Deadline misses and viewer drops",
                    &["timing/deadline_misses", "timing/viewer_dropped"],
                ),
                TextLogView::new("Station").with_origin("/station").into(),
            ],
        ),
    ]))
}
