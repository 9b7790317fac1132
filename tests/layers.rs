//! The layers of ARCHITECTURE.md hold: each crate's dependency tree (normal and build
//! dependencies, as `cargo tree` resolves them for that crate alone) lacks what sits above it.

use std::process::Command;

/// The crates of `package`'s dependency tree, one name per line.
fn tree(package: &str) -> String {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "-p", package, "-e", "normal,build"])
        .args(["--prefix", "none", "--format", "{p}"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(|name| format!("{name}\n"))
        .collect()
}

fn has(tree: &str, name: &str) -> bool {
    tree.lines().any(|l| l == name)
}

#[test]
fn each_layer_builds_without_the_layers_above_it() {
    let rules: &[(&str, &[&str], &[&str])] = &[
        // (crate, must have, must not have)
        ("eha-model", &[], &["eha-msg", "eha-config", "iceoryx2"]),
        // The samples and the slots depend on nothing (the bus turns iceoryx2 on).
        (
            "eha-msg",
            &[],
            &["iceoryx2", "eha-model", "eha-config", "eha-bus"],
        ),
        ("eha-config", &["eha-msg"], &["iceoryx2", "eha-bus"]),
        // A control law builds and tests without the bus.
        (
            "eha-controller",
            &["eha-msg", "eha-config"],
            &["iceoryx2", "eha-bus", "eha-runtime"],
        ),
        (
            "eha-bus",
            &["iceoryx2", "eha-msg"],
            &["eha-config", "eha-model"],
        ),
        // Readers of logs depend on the log's format, not on the recorder or the bus.
        (
            "eha-log",
            &["parquet"],
            &["iceoryx2", "eha-recorder", "eha-bus"],
        ),
        (
            "eha-friction-id",
            &["eha-log"],
            &["iceoryx2", "eha-recorder", "rerun"],
        ),
        (
            "eha-runtime",
            &["eha-bus"],
            &["eha-controller", "eha-plant", "rerun", "parquet"],
        ),
        // A user's controller crate gets the messages, the bus and the controller runtime.
        (
            "eha-sdk",
            &["eha-msg", "eha-bus", "eha-runtime"],
            &[
                "eha-plant",
                "eha-recorder",
                "eha-log",
                "rerun",
                "parquet",
                "eha-launch",
                "eha-bridge",
                "zenoh",
            ],
        ),
        // The network side is a reader of the bus: it knows no laws, plant or logs.
        (
            "eha-bridge",
            &["zenoh", "eha-bus", "eha-msg"],
            &[
                "eha-controller",
                "eha-plant",
                "eha-log",
                "eha-recorder",
                "rerun",
            ],
        ),
        // Only the tools that reach other machines bring the network in.
        ("eha-runtime", &[], &["zenoh"]),
        ("eha-controller", &[], &["zenoh"]),
    ];
    for (package, needed, banned) in rules {
        let t = tree(package);
        for n in *needed {
            assert!(has(&t, n), "{package} should depend on {n}:\n{t}");
        }
        for b in *banned {
            assert!(!has(&t, b), "{package} depends on {b}:\n{t}");
        }
    }
}
