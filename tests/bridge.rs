//! The rig from another machine, through its bridge over Zenoh on loopback: a remote
//! recorder, remote status, tuning and its refusal, and the remote tools' bad input.

mod common;

use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

use common::*;
use eha_log::{column_f64, column_u64, read_log};

/// `--set` flags of a rig whose bridge listens on `endpoint`, and more.
fn bridged(endpoint: &str, more: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "--set",
        "viewer.mode=off",
        "--set",
        "bridge.enabled=true",
        "--set",
    ]
    .map(String::from)
    .to_vec();
    v.push(format!("bridge.listen=[\"{endpoint}\"]"));
    for m in more {
        v.push("--set".into());
        v.push(m.to_string());
    }
    v
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// `eha recorder --remote` of the world's rig into `dir`, in the background.
fn remote_recorder(w: &World, endpoint: &str, dir: &std::path::Path) -> Child {
    w.command()
        .args(["recorder", "launch/emulator.toml", "--rig-id", &w.rig_id()])
        .args(["--remote", endpoint, "--out"])
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("eha recorder starts")
}

/// Waits for `child` for up to `limit`, then kills it; its output.
fn wait_or_kill(mut child: Child, limit: Duration) -> Output {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let o = child.wait_with_output().unwrap();
    panic!("did not end within {limit:?}: {}", stderr(&o));
}

/// Every column of the log in `dir`, its batches joined into one.
fn log_table(dir: &std::path::Path) -> arrow::record_batch::RecordBatch {
    let batches = read_log(dir).unwrap();
    arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap()
}

/// Lockstep with a bridge that waits for a remote subscriber: the recorder on the "other
/// machine" writes the log the local recorder writes, row for row and column for column, and
/// stops by itself when the rig does.
#[test]
fn a_remote_recorder_logs_what_the_local_one_logs() {
    let _one = exclusive();
    let w = World::new("bridgelog");
    let endpoint = free_endpoint();
    let remote_dir = w.out("remote");
    let flags = bridged(&endpoint, &["bridge.wait_for_subscriber=20"]);
    let mut args = vec!["--lockstep", "--duration", "2"];
    args.extend(refs(&flags));
    let up = w.spawn_up("run", &args);
    let recorder = remote_recorder(&w, &endpoint, &remote_dir);
    let o = up.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let r = wait_or_kill(recorder, Duration::from_secs(30));
    assert!(r.status.success(), "{}", stderr(&r));

    let local = log_table(&w.out("run"));
    let remote = log_table(&remote_dir);
    assert_eq!(local.num_rows(), 10_000);
    assert_eq!(remote.schema(), local.schema());
    for (k, field) in local.schema().fields().iter().enumerate() {
        assert_eq!(
            remote.column(k).to_data(),
            local.column(k).to_data(),
            "column {}",
            field.name()
        );
    }
    let remote_report = report(&remote_dir, "recorder.json");
    assert_eq!(remote_report["seq_gaps"], 0);
    let bridge = report(&w.out("run"), "bridge.json");
    assert_eq!(bridge["dropped"], 0, "{bridge}");
    assert_eq!(bridge["subscriber_at_start"], true, "{bridge}");
}

/// `eha status`, `get` and `set` with `--remote`: a rig that allows remote tuning takes the
/// change and logs it at the tick it took effect; one that does not refuses it (exit 2) and
/// changes nothing; the status shows the stages, the loop and the bridge.
#[test]
fn remote_tuning_takes_effect_only_where_the_bridge_allows_it() {
    let _one = exclusive();
    let w = World::new("bridgetune");
    for allowed in [true, false] {
        let endpoint = free_endpoint();
        let flags = bridged(&endpoint, &[&format!("bridge.remote_tuning={allowed}")]);
        let run = format!("run-{allowed}");
        let mut args = vec!["--duration", "6"];
        args.extend(refs(&flags));
        let up = w.spawn_up(&run, &args);
        w.wait_running(&w.rig_id());
        let remote = |args: &[&str]| {
            w.command()
                .args(args)
                .args(["--rig-id", &w.rig_id(), "--remote", &endpoint])
                .output()
                .unwrap()
        };
        let status = remote(&["status"]);
        let text = String::from_utf8_lossy(&status.stdout);
        assert!(status.status.success(), "{}", stderr(&status));
        for needle in [
            "controller",
            "recorder",
            "bridge",
            "station running",
            "bridge: sent",
            // The status tool is itself a remote subscriber of every topic.
            "remote subscribers yes",
        ] {
            assert!(text.contains(needle), "{needle}: {text}");
        }
        let got = remote(&["get"]);
        assert!(got.status.success(), "{}", stderr(&got));
        assert!(String::from_utf8_lossy(&got.stdout).contains("controller.estimate.gamma = 500.0"));
        let set = remote(&["set", "controller.estimate.gamma=50"]);
        let tick = if allowed {
            let out = String::from_utf8_lossy(&set.stdout).into_owned();
            assert!(set.status.success(), "{}", stderr(&set));
            let tick: u64 = out
                .split("applied from tick ")
                .nth(1)
                .and_then(|t| t.split_whitespace().next())
                .and_then(|t| t.parse().ok())
                .unwrap_or_else(|| panic!("no tick in {out}"));
            Some(tick)
        } else {
            assert_eq!(set.status.code(), Some(2), "{}", stderr(&set));
            assert!(
                stderr(&set).contains("bridge.remote_tuning = false"),
                "{}",
                stderr(&set)
            );
            assert!(stderr(&set).contains("nothing changed"), "{}", stderr(&set));
            None
        };
        // The rig's end does not matter here (a loaded machine may trip it): its log does.
        let o = up.wait_with_output().unwrap();
        if !allowed {
            assert!(
                stderr(&o).contains("tuning refused: remote tuning is off"),
                "{}",
                stderr(&o)
            );
        }
        let log = read_log(&w.out(&run)).unwrap();
        let seq = column_u64(&log, "tuning.seq", "log").unwrap();
        let gamma = column_f64(&log, "tuning.gamma", "log").unwrap();
        let changes: Vec<(u64, f64)> = seq
            .iter()
            .zip(&gamma)
            .filter_map(|(s, g)| Some(((*s)?, *g)))
            .collect();
        let mut expected = vec![(0, 500.0)];
        expected.extend(tick.map(|t| (t, 50.0)));
        assert_eq!(changes, expected, "remote tuning allowed: {allowed}");
    }
}

/// A remote tool with an endpoint of the wrong form (exit 2), one nothing listens on (exit 1,
/// within its patience), and a "bridge" that sends another layout of the status (exit 2,
/// both layouts named): one line each, never a hang.
#[test]
fn remote_tools_refuse_bad_endpoints_and_foreign_layouts() {
    let w = World::new("bridgebad");
    let run = |args: &[&str]| {
        let t0 = Instant::now();
        let o = w.command().args(args).output().unwrap();
        (o, t0.elapsed())
    };
    for bad in ["127.0.0.1:7447", "udp/127.0.0.1:7447", "tcp/127.0.0.1"] {
        let (o, _) = run(&["status", "--remote", bad]);
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains(bad), "{}", stderr(&o));
        assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
    }
    // A rig file whose bridge cannot work: refused before anything starts.
    for (listen, says) in [
        ("[\"bogus\"]", "endpoint bogus: not an endpoint"),
        (
            "[\"tls/127.0.0.1:7999\"]",
            "TLS needs the certificate authority",
        ),
        ("[]", "neither listen nor connect"),
    ] {
        let listen = format!("bridge.listen={listen}");
        let o = w.up("never", &["--set", "bridge.enabled=true", "--set", &listen]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{listen}: {err}");
        assert!(err.contains(says), "{listen}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{listen}: {err}");
        assert!(!w.out("never").exists(), "{listen}: a run was started");
    }
    let nobody = free_endpoint();
    for args in [
        vec!["status"],
        vec!["get"],
        vec!["set", "controller.p_gain=3"],
    ] {
        let mut a = args.clone();
        a.extend(["--remote", &nobody]);
        let (o, took) = run(&a);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(&nobody), "{}", stderr(&o));
        assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
        assert!(took < Duration::from_secs(30), "{args:?} took {took:?}");
    }

    // A peer that sends `status` in a layout of its own on the rig's key.
    let endpoint = free_endpoint();
    let link = eha_bridge::Link {
        mode: Some(eha_config::BridgeMode::Peer),
        listen: vec![endpoint.clone()],
        ..Default::default()
    };
    let session = link.open().unwrap();
    let key = eha_bridge::wire::key("foreign", "status");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            use zenoh::Wait;
            let mut attachment = 1u64.to_le_bytes().to_vec();
            attachment
                .extend_from_slice(b"eha::StatusSample/9 (96 bytes, fingerprint 0123456789abcdef)");
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = session
                    .put(&key, vec![0u8; 96])
                    .attachment(attachment.clone())
                    .wait();
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    // The status tool, a remote recorder and a remote viewer: each refuses it in one line.
    let (out, rrd) = (w.out("foreign"), w.out("foreign.rrd"));
    let tools = [
        vec!["status", "--rig-id", "foreign"],
        vec![
            "recorder",
            "--rig-id",
            "foreign",
            "--out",
            out.to_str().unwrap(),
        ],
        vec![
            "viewer",
            "--rig-id",
            "foreign",
            "--save",
            rrd.to_str().unwrap(),
        ],
    ];
    let results: Vec<_> = tools
        .iter()
        .map(|tool| {
            let mut a = tool.clone();
            a.extend(["--remote", &endpoint]);
            let (o, _) = run(&a);
            (tool[0], o)
        })
        .collect();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    sender.join().unwrap();
    for (tool, o) in results {
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{tool}: {err}");
        assert!(
            err.contains("eha::StatusSample/9 (96 bytes"),
            "{tool}: {err}"
        );
        assert!(err.contains("eha::StatusSample/2 ("), "{tool}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{tool}: {err}");
    }
}

/// `openssl` with `args` in `dir`.
fn openssl(dir: &std::path::Path, args: &[&str]) {
    let o = std::process::Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("openssl runs (.ci/run installs it)");
    assert!(o.status.success(), "openssl {args:?}: {}", stderr(&o));
}

/// A certificate authority `name` in `dir` (`name.pem`, `name.key`) and, signed by it, a
/// certificate for localhost (`name-rig.pem`, `name-rig.key`).
fn authority(dir: &std::path::Path, name: &str) {
    let (pem, key) = (format!("{name}.pem"), format!("{name}.key"));
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "2",
            "-subj",
            "/CN=lab-ca",
            "-keyout",
            &key,
            "-out",
            &pem,
        ],
    );
    let (rig_key, csr) = (format!("{name}-rig.key"), format!("{name}-rig.csr"));
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-subj",
            "/CN=localhost",
            "-keyout",
            &rig_key,
            "-out",
            &csr,
        ],
    );
    std::fs::write(
        dir.join("san.txt"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1\n",
    )
    .unwrap();
    let rig_pem = format!("{name}-rig.pem");
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &pem,
            "-CAkey",
            &key,
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            "san.txt",
            "-out",
            &rig_pem,
        ],
    );
}

/// A bridge on a `tls/` endpoint with mutual TLS, as README "Several machines" sets it up: a
/// tool that trusts the lab's authority and shows a certificate of it gets the rig; one that
/// trusts another authority, shows no certificate, or names no authority does not.
#[test]
fn a_tls_bridge_answers_only_who_trusts_its_certificate() {
    let _one = exclusive();
    let w = World::new("bridgetls");
    let certs = w.out("certs");
    std::fs::create_dir_all(&certs).unwrap();
    authority(&certs, "lab");
    authority(&certs, "other");
    let file = |n: &str| certs.join(n).display().to_string();
    let port = free_endpoint().rsplit(':').next().unwrap().to_string();
    let endpoint = format!("tls/localhost:{port}");
    let tls = format!(
        "bridge.tls={{root_ca_certificate=\"{}\", certificate=\"{}\", private_key=\"{}\", mtls=true}}",
        file("lab.pem"),
        file("lab-rig.pem"),
        file("lab-rig.key")
    );
    let flags = bridged(&format!("tls/127.0.0.1:{port}"), &[&tls]);
    let mut args = vec!["--duration", "5"];
    args.extend(refs(&flags));
    let up = w.spawn_up("run", &args);
    w.wait_running(&w.rig_id());
    // The laptop's certificate, of the lab's authority (authority() made "lab-rig" for
    // localhost; the client's name does not matter to the bridge).
    let get = |ca: Option<&str>, cert: bool| {
        let mut c = w.command();
        c.args(["get", "--rig-id", &w.rig_id(), "--remote", &endpoint]);
        if let Some(ca) = ca {
            c.args(["--tls-ca", &file(ca)]);
        }
        if cert {
            c.args([
                "--tls-cert",
                &file("lab-rig.pem"),
                "--tls-key",
                &file("lab-rig.key"),
            ]);
        }
        c.output().unwrap()
    };
    let trusted = get(Some("lab.pem"), true);
    assert!(trusted.status.success(), "{}", stderr(&trusted));
    assert!(String::from_utf8_lossy(&trusted.stdout).contains("controller.estimate.gamma"));
    let foreign = get(Some("other.pem"), true);
    assert_eq!(foreign.status.code(), Some(1), "{}", stderr(&foreign));
    assert!(
        stderr(&foreign).contains("--tls-ca"),
        "{}",
        stderr(&foreign)
    );
    let anonymous = get(Some("lab.pem"), false);
    assert_eq!(anonymous.status.code(), Some(1), "{}", stderr(&anonymous));
    let none = get(None, false);
    assert_eq!(none.status.code(), Some(2), "{}", stderr(&none));
    assert!(stderr(&none).contains("--tls-ca FILE"), "{}", stderr(&none));
    up.wait_with_output().unwrap();
}

/// Real time with a remote recorder stopped (SIGSTOP) for 1 s: the rig runs on untouched
/// (no trip), and what the remote log has is the local log's: every row it holds equals the
/// local row of that tick, its report counts the ticks it lacks, and the bridge's report
/// accounts for what it dropped.
#[test]
fn a_stalled_remote_recorder_never_reaches_the_loop() {
    let _one = exclusive();
    let w = World::new("bridgestall");
    let remote_dir = w.out("remote");
    let ((o, dir), _) = untripped("bridged run", |k| {
        let endpoint = free_endpoint();
        let run = format!("run{k}");
        let flags = bridged(&endpoint, &[]);
        let mut args = vec!["--duration", "5"];
        args.extend(refs(&flags));
        let _ = std::fs::remove_dir_all(&remote_dir);
        let up = w.spawn_up(&run, &args);
        let recorder = remote_recorder(&w, &endpoint, &remote_dir);
        w.wait_running(&w.rig_id());
        std::thread::sleep(Duration::from_millis(1500));
        kill(recorder.id() as i32, libc::SIGSTOP);
        std::thread::sleep(Duration::from_secs(1));
        kill(recorder.id() as i32, libc::SIGCONT);
        let o = up.wait_with_output().unwrap();
        let r = wait_or_kill(recorder, Duration::from_secs(30));
        assert!(r.status.success(), "{}", stderr(&r));
        ((o, w.out(&run)), w.out(&run))
    });
    assert!(o.status.success(), "{}", stderr(&o));
    let local = log_table(&dir);
    let remote = log_table(&remote_dir);
    let seqs = |t: &arrow::record_batch::RecordBatch| -> Vec<u64> {
        let c = t.column_by_name("sensor.seq").unwrap();
        let a = c
            .as_any()
            .downcast_ref::<arrow::array::UInt64Array>()
            .unwrap();
        a.values().to_vec()
    };
    let (ls, rs) = (seqs(&local), seqs(&remote));
    let report = report(&remote_dir, "recorder.json");
    let span = rs.last().unwrap() - rs.first().unwrap() + 1;
    assert_eq!(
        report["rows"].as_u64().unwrap() + report["seq_gaps"].as_u64().unwrap(),
        span
    );
    // Each remote row is the local row of its tick, column for column.
    // A value's bits, or none where the row lacks it (a tick the controller skipped).
    let x = |t: &arrow::record_batch::RecordBatch, name: &str| -> Vec<Option<u64>> {
        let c = t.column_by_name(name).unwrap();
        let a = c
            .as_any()
            .downcast_ref::<arrow::array::Float64Array>()
            .unwrap();
        a.iter().map(|v| v.map(f64::to_bits)).collect()
    };
    for name in ["sensor.x", "command.i_v", "telemetry.e", "truth.f_friction"] {
        let (lx, rx) = (x(&local, name), x(&remote, name));
        for (k, s) in rs.iter().enumerate() {
            let i = ls.binary_search(s).unwrap();
            assert_eq!(rx[k], lx[i], "{name} at tick {s}");
        }
    }
    let bridge = common::report(&dir, "bridge.json");
    assert!(bridge["sent"].as_u64().unwrap() > 0, "{bridge}");
    // What the bridge dropped is what the remote log lacks (blocks of up to 64 ticks).
    if bridge["dropped"].as_u64().unwrap() == 0 {
        assert_eq!(report["seq_gaps"], 0, "{report} {bridge}");
    }
}

/// A bridge killed mid-run (kill -9: no last report) is a remote recorder's dead peer: it
/// ends within the silence it allows with one line that names the bridge and exit 1, its
/// log closed and readable with what came; the rig runs on without the bridge.
#[test]
fn a_remote_recorder_whose_bridge_dies_ends_with_what_came() {
    let _one = exclusive();
    let w = World::new("bridgedead");
    let endpoint = free_endpoint();
    let remote_dir = w.out("remote");
    let flags = bridged(&endpoint, &[]);
    let mut args = vec!["--duration", "15"];
    args.extend(refs(&flags));
    let up = w.spawn_up("run", &args);
    let recorder = remote_recorder(&w, &endpoint, &remote_dir);
    let bridge = stage_pid(&w.out("run"), "bridge");
    w.wait_status(&w.rig_id(), "loop: station", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(2));
    kill(bridge, libc::SIGKILL);
    let r = wait_or_kill(recorder, Duration::from_secs(30));
    let err = stderr(&r);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&endpoint) && err.contains("sent nothing for 5 s"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let report = report(&remote_dir, "recorder.json");
    let rows = report["rows"].as_u64().unwrap();
    assert!(rows > 0, "{report}");
    assert_eq!(log_table(&remote_dir).num_rows() as u64, rows);
    let o = up.wait_with_output().unwrap();
    assert!(stderr(&o).contains("stage bridge died"), "{}", stderr(&o));
}
