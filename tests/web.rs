//! The live view in a browser: a running rig with `[viewer] mode = "web"` serves rerun's web
//! viewer, and headless Chromium (Debian's, driven by Playwright from PyPI in
//! target/eha-web-venv, made here when missing) draws it: its screenshot is not an empty page.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::*;

/// The environment's Python, with Playwright installed.
fn playwright_python() -> PathBuf {
    let venv = repo().join("target/eha-web-venv");
    let python = venv.join("bin/python");
    let ready = |p: &PathBuf| {
        Command::new(p)
            .args(["-c", "import playwright.sync_api"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&python) {
        let run = |cmd: &mut Command| {
            let o = cmd.output().expect("python3 runs");
            assert!(o.status.success(), "{cmd:?}: {}", stderr(&o));
        };
        run(Command::new("python3").arg("-m").arg("venv").arg(&venv));
        run(Command::new(&python).args(["-m", "pip", "install", "-q", "playwright"]));
    }
    assert!(
        ready(&python),
        "{} cannot import playwright",
        python.display()
    );
    python
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The share of pixels of `shot` that differ from the empty page's, and its distinct colours.
fn drawn(shot: &Path, empty: &Path) -> (f64, usize) {
    let a = image::open(shot).unwrap().to_rgb8();
    let b = image::open(empty).unwrap().to_rgb8();
    assert_eq!(a.dimensions(), b.dimensions());
    let differ = a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count();
    let colours: std::collections::HashSet<[u8; 3]> = a.pixels().map(|p| p.0).collect();
    (differ as f64 / a.pixels().len() as f64, colours.len())
}

#[test]
fn a_browser_shows_the_live_view_of_a_running_rig() {
    assert!(
        Path::new("/usr/bin/chromium").exists(),
        "the test drives /usr/bin/chromium (Debian's chromium package; .ci/run installs it)"
    );
    let python = playwright_python();
    let _one = exclusive();
    let w = World::new("web");
    let (web, grpc) = (free_port(), free_port());
    let flags = [
        "viewer.mode=web".to_string(),
        format!("viewer.web_port={web}"),
        format!("viewer.grpc_port={grpc}"),
    ];
    let mut args = vec!["--duration", "120"];
    for f in &flags {
        args.extend(["--set", f]);
    }
    let mut up = Launched(w.spawn_up("run", &args));
    // Whether the loop trips on a loaded machine does not matter here: the view shows either.
    w.wait_status(&w.rig_id(), "loop: station", Duration::from_secs(60));
    let (shot, empty) = (w.out("web.png"), w.out("empty.png"));
    // The plain address, as a colleague types it: it leads on to the rig's view.
    let url = format!("http://localhost:{web}/");
    let o = Command::new(&python)
        .arg(repo().join("tests/web/screenshot.py"))
        .args([
            url.as_str(),
            &shot.display().to_string(),
            &empty.display().to_string(),
            "10",
        ])
        .output()
        .expect("python runs");
    up.stop();
    assert!(o.status.success(), "screenshot.py: {}", stderr(&o));
    // The plain address led on to the view of this rig's data, not rerun's welcome screen:
    // the viewer rewrites the address of the data source it opened into its own encoding.
    let landed = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert_eq!(
        landed,
        format!("http://localhost:{web}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Fproxy")
    );
    let (share, colours) = drawn(&shot, &empty);
    // The empty page is one colour; the viewer's panels, plots and text change a fifth of
    // it in thousands of colours (on its light background: 24-26 %, 6 000-13 000 colours).
    assert!(
        share > 0.1 && colours > 500,
        "{share} of the pixels drawn, {colours} colours"
    );
}
