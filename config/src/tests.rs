use crate::*;

#[test]
fn empty_file_is_the_papers_rig() {
    let rig = RigFile::parse("", "t", &[]).unwrap();
    assert_eq!(rig, RigFile::default());
    assert_eq!(rig.rig.ticks(2.0), 10_000);
    assert_eq!(rig.i_max(), 0.05);
}

#[test]
fn unknown_key_is_refused_with_its_name() {
    let e = RigFile::parse("[actuator]\nbore = 2.0\n", "t.toml", &[]).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("bore") && msg.starts_with("t.toml"), "{msg}");
    assert!(!msg.contains('\n'));
    let e = RigFile::parse(
        "[reference]\nkind = \"sine\"\namplitude = 0.01\nfrequency = 1\nwobble = 1\n",
        "t",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().contains("wobble"), "{e}");
}

#[test]
fn wrong_type_and_bad_value() {
    let e = RigFile::parse("[actuator]\na_p = \"big\"\n", "t", &[]).unwrap_err();
    assert!(e.to_string().contains("a_p"), "{e}");
    let e = RigFile::parse("[actuator]\na_p = -1e-3\n", "t", &[]).unwrap_err();
    assert!(e.to_string().contains("actuator.a_p = -0.001"), "{e}");
    let e = RigFile::parse("[controller]\npoles = [-300, 10, -300]\n", "t", &[]).unwrap_err();
    assert!(e.to_string().contains("controller.poles[1]"), "{e}");
    let e = RigFile::parse(
        "[reference]\nkind = \"sine\"\namplitude = 0.06\nfrequency = 1\n",
        "t",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().contains("reference.amplitude"), "{e}");
}

#[test]
fn overrides_set_nested_keys() {
    let rig = RigFile::parse(
        "",
        "t",
        &[
            "plant.friction.scale=2".into(),
            "controller.estimate.mode=viscous".into(),
            "controller.poles={ real = -300.0, pair_re = -200.0, pair_im = 100.0 }".into(),
            "rig.id=bench-1".into(),
        ],
    )
    .unwrap();
    assert_eq!(rig.plant.friction.scale, 2.0);
    assert_eq!(rig.controller.estimate.mode, EstimateMode::Viscous);
    assert_eq!(rig.rig.id, "bench-1");
    assert!(matches!(rig.controller.poles, Poles::RealAndPair { .. }));
    let e = RigFile::parse("", "t", &["plant.friction.scale".into()]).unwrap_err();
    assert!(
        e.to_string().starts_with("--set plant.friction.scale"),
        "{e}"
    );
    let e = RigFile::parse("", "t", &["plant.friction.scale=-1".into()]).unwrap_err();
    assert!(e.to_string().contains("plant.friction.scale"), "{e}");
}

/// The sections of docs/rig-file.md: the tables each heading names (`[plant.load]`,
/// `[process.<stage>]`), split into segments, and the backticked names of its text.
fn doc_sections(doc: &str) -> Vec<(Vec<Vec<String>>, Vec<String>)> {
    let ticks = |line: &str| -> Vec<String> {
        line.split('`')
            .skip(1)
            .step_by(2)
            .map(String::from)
            .collect()
    };
    let mut sections: Vec<(Vec<Vec<String>>, Vec<String>)> = Vec::new();
    for line in doc.lines() {
        if line.starts_with('#') {
            let tables = ticks(line)
                .iter()
                .filter_map(|t| t.strip_prefix('[')?.strip_suffix(']').map(String::from))
                .map(|t| t.split('.').map(String::from).collect())
                .collect();
            sections.push((tables, Vec::new()));
        } else if let Some((_, names)) = sections.last_mut() {
            names.extend(ticks(line));
        }
    }
    sections
}

/// Segment `pattern` names segment `seg`: itself, or a placeholder (`<channel>`, `*`).
fn names_segment(pattern: &str, seg: &str) -> bool {
    pattern == seg || pattern == "*" || (pattern.starts_with('<') && pattern.ends_with('>'))
}

/// Where docs/rig-file.md documents `key` (its segments): the section of the deepest
/// table that holds it, if a name there is the key or ends it (`up.f_v`, `load.stiffness`,
/// `calibration.<channel>.gain`, `up.*`) and reaches at least to that table.
fn documented(sections: &[(Vec<Vec<String>>, Vec<String>)], key: &[&str]) -> bool {
    let holds = |t: &Vec<String>| {
        t.len() < key.len() && t.iter().zip(key).all(|(p, s)| names_segment(p, s))
    };
    let Some(depth) = sections
        .iter()
        .flat_map(|(tables, _)| tables.iter().filter(|t| holds(t)).map(Vec::len))
        .max()
    else {
        return false;
    };
    // Every section of that table counts (a table may be described in two places).
    sections
        .iter()
        .filter(|(tables, _)| tables.iter().any(|t| holds(t) && t.len() == depth))
        .flat_map(|(_, names)| names)
        .any(|name| {
            let q: Vec<&str> = name.split('.').collect();
            q.len() <= key.len()
                && q.len() >= key.len() - depth
                && q.iter()
                    .zip(&key[key.len() - q.len()..])
                    .all(|(p, s)| names_segment(p, s))
        })
}

/// docs/rig-file.md documents every key of the rig file in the section of its table.
#[test]
fn every_key_is_documented() {
    let doc = include_str!("../../docs/rig-file.md");
    let sections = doc_sections(doc);
    let mut rig = RigFile::default();
    rig.controller.i_max = Some(0.05);
    rig.station.deadline = Some(1e-4);
    rig.process
        .insert("controller".into(), ProcessConfig::default());
    let table: toml::Table = toml::from_str(&rig.to_toml()).unwrap();
    fn leaves(t: &toml::Table, path: &str, out: &mut Vec<String>) {
        for (k, v) in t {
            let key = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            match v {
                toml::Value::Table(inner) => leaves(inner, &key, out),
                _ => out.push(key),
            }
        }
    }
    let mut keys = Vec::new();
    leaves(&table, "", &mut keys);
    assert!(keys.len() > 100, "{}", keys.len());
    let missing: Vec<&String> = keys
        .iter()
        .filter(|k| !documented(&sections, &k.split('.').collect::<Vec<_>>()))
        .collect();
    assert!(missing.is_empty(), "undocumented keys: {missing:?}");
    // A name in another section does not count: `velocity` is documented under
    // [station.detectors], not under [plant].
    assert!(documented(&sections, &["station", "detectors", "velocity"]));
    assert!(!documented(&sections, &["plant", "velocity"]));
    assert!(!documented(&sections, &["plant", "friction", "up", "nope"]));
}

#[test]
fn a_friction_file_replaces_the_estimate_relative_to_the_rig_file() {
    let dir = std::env::temp_dir().join(format!("eha-frfile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("friction.toml"),
        "[up]\nf_v = 1400.0\nf_c = 240.0\nf_s = 390.0\nc_s = 0.024\ndelta = 1.0\ntau_s = 0.02\n\
         [down]\nf_v = 1100.0\nf_c = 190.0\nf_s = 300.0\nc_s = 0.021\ndelta = 1.0\n\
         [fit]\nmodel = \"memory\"\n[fit.up]\nsamples = 10\nr2 = 0.9\nrmse_n = 1.0\nnrmse = 0.01\n\
         loop_area_w = 1.0\nf_v_se = 1.0\nf_c_se = 1.0\nf_s_se = 1.0\nc_s_se = 0.001\n\
         [fit.down]\nsamples = 10\nr2 = 0.9\nrmse_n = 1.0\nnrmse = 0.01\nloop_area_w = 1.0\n\
         f_v_se = 1.0\nf_c_se = 1.0\nf_s_se = 1.0\nc_s_se = 0.001\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("rig.toml"),
        "[controller.estimate]\nfile = \"friction.toml\"\n",
    )
    .unwrap();
    let rig = RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
    assert_eq!(rig.controller.estimate.up.f_v, 1400.0);
    assert_eq!(rig.controller.estimate.down.c_s, 0.021);
    assert!(rig.controller.estimate.file.is_none());
    assert!(rig.notes["friction_file"].ends_with("friction.toml"));
    // The resolved file stands alone.
    let again = RigFile::parse(&rig.to_toml(), "resolved", &[]).unwrap();
    assert_eq!(again.controller.estimate, rig.controller.estimate);
    std::fs::write(
        dir.join("rig.toml"),
        "[controller.estimate]\nfile = \"nope.toml\"\n",
    )
    .unwrap();
    let e = RigFile::load(&dir.join("rig.toml"), &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope.toml"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resolved_file_round_trips() {
    let text = "[reference]\nkind = \"sine\"\namplitude = 0.02\nfrequency = 2.0\n";
    let rig = RigFile::parse(text, "t", &["reference.ramp=0.5".into()]).unwrap();
    let again = RigFile::parse(&rig.to_toml(), "t", &[]).unwrap();
    assert_eq!(rig, again);
}

/// A load profile is read relative to the rig file, its path made absolute so that the resolved
/// file stands alone; a bad row is refused naming the file and its line; the law refuses one.
#[test]
fn a_load_profile_is_read_with_the_rig_file() {
    let dir = std::env::temp_dir().join(format!("eha-profile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("press.csv"), "t,F\n0,0\n0.5,1500\n1.0,0\n").unwrap();
    std::fs::write(
        dir.join("rig.toml"),
        "[plant.load]\nprofile = \"press.csv\"\nrepeat = true\nforce = 100.0\n",
    )
    .unwrap();
    let rig = RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
    let load = &rig.plant.load;
    assert_eq!(load.samples.t, [0.0, 0.5, 1.0]);
    assert_eq!(load.force_at(1.25, 0.0, 0.0), 100.0 + 750.0);
    let again = RigFile::parse(&rig.to_toml(), "resolved", &[]).unwrap();
    assert_eq!(again.plant.load, rig.plant.load);

    std::fs::write(dir.join("press.csv"), "t,F\n0,0\n0.5,lots\n").unwrap();
    let e = RigFile::load(&dir.join("rig.toml"), &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("plant.load.profile") && e.contains("press.csv") && e.contains("line 3"),
        "{e}"
    );
    let e = RigFile::parse("[controller.load]\nprofile = \"press.csv\"\n", "t", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("controller.load.profile"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A rig RK4 cannot integrate at its substeps is refused with one line that names the
/// smallest stable count and the stiffest path; with that count it loads.
#[test]
fn a_rig_that_cannot_be_integrated_is_refused_with_the_substeps_it_needs() {
    let e = RigFile::parse("[plant.friction]\ngamma = 5e4\n", "t", &[])
        .unwrap_err()
        .to_string();
    assert!(!e.contains('\n'), "{e}");
    assert!(
        e.contains("plant.substeps = 4: must be >= ") && e.contains("friction slope"),
        "{e}"
    );
    let needed: u32 = e
        .split(">= ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(needed > 4, "{e}");
    let ok = format!("[plant]\nsubsteps = {needed}\n[plant.friction]\ngamma = 5e4\n");
    RigFile::parse(&ok, "t", &[]).unwrap();
    let short = format!(
        "[plant]\nsubsteps = {}\n[plant.friction]\ngamma = 5e4\n",
        needed - 1
    );
    assert!(RigFile::parse(&short, "t", &[]).is_err());
}
