//! `eha friction-id fit`: identify friction from logged experiments and write the friction
//! file that a rig file's `controller.estimate.file` names.

use eha_config::ReferenceConfig;
use eha_config::RigFile;
use eha_friction_id::{Mapping, Model, Options};

use crate::cli::FrictionFitArgs;
use eha_runtime::stage::Failure;

fn usage(e: impl std::fmt::Display) -> Failure {
    Failure::Usage(e.to_string())
}

/// The rig whose actuator turns pressures into forces: `--rig`, else the sidecar of a run
/// folder (the folder given, or the one of the log file given).
fn rig_for(args: &FrictionFitArgs) -> Result<RigFile, Failure> {
    if let Some(path) = &args.rig {
        return eha_runtime::stage::load_rig_file(path, &[]);
    }
    let first = &args.logs[0];
    if !first.exists() {
        return Err(Failure::Usage(format!(
            "{}: no such file or folder",
            first.display()
        )));
    }
    let folder = match first.parent() {
        _ if first.is_dir() => first.as_path(),
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    };
    if folder.join("run.toml").exists() {
        return eha_log::sidecar::rig(folder).map_err(Failure::Usage);
    }
    Err(Failure::Usage(format!(
        "{}: no run.toml beside the log; pass --rig RIG (its [actuator] gives the piston area and mass)",
        first.display()
    )))
}

/// Writes `path` whole or not at all, so that a controller starting meanwhile reads the old
/// coefficients or the new ones, never half a file; a file it replaces is kept beside it as
/// `NAME.previous.toml` (a fit gone wrong must not cost the lab the coefficients it runs
/// with). Returns where the replaced file went.
fn replace(path: &std::path::Path, text: &str) -> std::io::Result<Option<std::path::PathBuf>> {
    let sibling = |suffix: &str| {
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        let ext = path
            .extension()
            .map(|e| format!(".{}", e.to_string_lossy()))
            .unwrap_or_default();
        path.with_file_name(format!("{stem}.{suffix}{ext}"))
    };
    let partial = sibling("partial");
    if let Err(e) = std::fs::write(&partial, text) {
        let _ = std::fs::remove_file(&partial);
        return Err(e);
    }
    let kept = if path.exists() {
        let kept = sibling("previous");
        std::fs::copy(path, &kept)?;
        Some(kept)
    } else {
        None
    };
    std::fs::rename(&partial, path)?;
    Ok(kept)
}

pub fn fit(args: &FrictionFitArgs) -> Result<(), Failure> {
    eha_friction_id::check_settings(args.delta, args.v_min, args.settle, args.skip)
        .map_err(usage)?;
    let rig = rig_for(args)?;
    let maps = args
        .map
        .iter()
        .map(|m| Mapping::parse(m))
        .collect::<Result<Vec<_>, _>>()
        .map_err(usage)?;
    let skip_s = args.skip.unwrap_or(match &rig.reference {
        ReferenceConfig::Sine { ramp, .. } | ReferenceConfig::MultiSine { ramp, .. } => *ramp,
        _ => 0.0,
    });
    let opts = Options {
        logs: args.logs.clone(),
        model: match args.model.as_str() {
            "static" => Model::Static,
            "memory" => Model::Memory,
            other => return Err(usage(format!("--model {other}: must be static or memory"))),
        },
        maps,
        skip_s,
        v_min: args.v_min,
        settle_m: args.settle,
        sg_window: args.sg_window,
        sg_order: args.sg_order,
        delta: args.delta,
        rig,
    };
    let outcome = eha_friction_id::run(&opts).map_err(usage)?;
    print!("{}", outcome.report());
    let file = outcome.friction_file();
    let text = toml::to_string(&file).map_err(|e| Failure::Runtime(e.into()))?;
    let io = |e: std::io::Error| usage(format!("{}: {e}", args.out.display()));
    match replace(&args.out, &text).map_err(io)? {
        Some(kept) => println!(
            "wrote {} (the file it replaced is kept as {})",
            args.out.display(),
            kept.display()
        ),
        None => println!("wrote {}", args.out.display()),
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).map_err(|e| usage(format!("{}: {e}", dir.display())))?;
        eha_friction_id::plots::fig2(&dir.join("fig2.png"), &outcome).map_err(usage)?;
        eha_friction_id::plots::fig3(
            &dir.join("fig3.png"),
            &outcome,
            opts.rig.controller.estimate.gamma,
        )
        .map_err(usage)?;
        println!(
            "wrote {} and {}",
            dir.join("fig2.png").display(),
            dir.join("fig3.png").display()
        );
    }
    Ok(())
}
