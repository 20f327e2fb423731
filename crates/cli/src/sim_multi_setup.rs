//! `safeloop setup --plant segway-pair DIR`: the multi-agent loop's files (one controller
//! configuration, per agent an actuator and a plant configuration), written by
//! `daemon::multi::setup`; and `safeloop replay` of a multi-agent controller log.

use std::path::Path;

use anyhow::Result;

use daemon::setup::SetupOptions;

/// `--plant` of `safeloop setup`: a single-agent plant as before, or a multi-agent builtin.
pub fn plant_arg(s: &str) -> Result<String, String> {
    if multi::user::is_multi_agent_plant(s) && !s.ends_with(".toml") {
        return Ok(s.to_string());
    }
    crate::args::plant(s)
}

/// Runs `safeloop setup` into `dir` for a multi-agent plant (`None`: a single-agent one, not
/// ours); `period_ms` is the period given on the command line (default 10 ms here).
pub fn setup(
    args: &SetupOptions,
    period_ms: Option<f64>,
    dir: &Path,
    force: bool,
) -> Option<Result<()>> {
    if !multi::user::is_multi_agent_plant(&args.plant) || args.plant.ends_with(".toml") {
        return None;
    }
    Some(write(args, period_ms, dir, force))
}

fn write(args: &SetupOptions, period_ms: Option<f64>, dir: &Path, force: bool) -> Result<()> {
    let host: std::net::IpAddr = args.actuator_host.parse().map_err(|_| {
        anyhow::anyhow!(
            "--actuator-host `{}`: a multi-agent loop takes an IP address",
            args.actuator_host
        )
    })?;
    let opts = daemon::multi::MultiSetupOptions {
        plant: args.plant.clone(),
        period_ms: period_ms.unwrap_or(10.0),
        reference: args.reference.clone(),
        host,
        base_port: args.actuator_port,
        service: args.service.clone(),
        loop_id: args.loop_id,
        colouring: false,
    };
    daemon::multi::setup_write(&opts, dir, force)?;
    let d = dir.display();
    let files = daemon::multi::setup_files(&opts)?;
    println!("wrote {d}/safeloop.key and:");
    for (name, _) in &files {
        println!("  {d}/{name}");
    }
    println!(
        "per agent k: safeloop-plant --config {d}/agentk-plant.toml & safeloop-actuator --config {d}/agentk-actuator.toml\n\
         on the PC:   safeloop-controller --config {d}/controller.toml"
    );
    Ok(())
}

/// `safeloop replay` of a multi-agent controller log (`None`: another kind of log).
pub fn replay(log: &Path, json: bool) -> Option<Result<()>> {
    let contents = daemon::log::read_log(log).ok()?;
    if contents.meta.role() != Some(daemon::multi::ROLE) {
        return None;
    }
    Some((|| {
        let r = daemon::multi::replay(log)?;
        if json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            println!(
                "{}: {} joint steps, {} commands, {} differ",
                log.display(),
                r.steps,
                r.commands,
                r.mismatch_count
            );
        }
        anyhow::ensure!(
            r.mismatch_count == 0,
            "{}: the replay differs at joint steps {:?}",
            log.display(),
            r.mismatches
        );
        Ok(())
    })())
}
