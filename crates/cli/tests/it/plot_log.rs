//! `plot_log`: drawing a recorded run from an MCAP log, for each kind of log a run writes.

use std::path::{Path, PathBuf};

use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, Level, PlantState, RunLog, RunMeta, read_log,
};
use safeloop::plot::{LOG_PLOT_WIDTH, PlotError, log_plot_height, plot_log, plot_log_png};
use wire::{Command, Downlink, Uplink};

const STEPS: u64 = 400;
const PERIOD_NS: u64 = 10_000_000;

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("safeloop-plot-log");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    path
}

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Decodes the PNG and checks its size and that it has a drawing in it.
fn check_png(path: &Path, panels: usize) {
    let (w, h, rgb) = decode_png(path);
    assert_eq!((w, h), (LOG_PLOT_WIDTH, log_plot_height(panels)));
    let pixels = rgb.len() / 3;
    let inked = rgb.chunks(3).filter(|p| p != &[255, 255, 255]).count();
    assert!(
        inked > pixels / 50,
        "{}: only {inked} of {pixels} pixels are not white",
        path.display()
    );
}

/// A made-up run: a slow sine on the Segway's wheel, the tilt and the voltage inside their
/// limits, every third uplink and every fourth downlink lost.
fn sine(k: u64) -> f64 {
    (k as f64 * 0.02).sin()
}

fn plant_state(k: u64) -> PlantState {
    let s = sine(k);
    PlantState {
        step: k,
        time: k as f64 * 0.01,
        x: vec![10.0 * s, 0.05 * s, 0.0, 0.0],
        x_meas: vec![10.0 * s, 0.05 * s, 0.0, 0.0],
        u: vec![2.0 * s],
        y: vec![0.05 * s, 8.0 * s],
        violation: false,
        max_excess: -0.05,
        fallen: false,
    }
}

fn tick(k: u64) -> ActuatorTick {
    let s = sine(k);
    ActuatorTick {
        step: k,
        lateness_us: 12.0,
        x: vec![10.0 * s, 0.05 * s, 0.0, 0.0],
        uplink: (!k.is_multiple_of(3)).then(|| Uplink {
            step: k,
            command: Command::Input(vec![2.0 * s]),
        }),
        u: vec![2.0 * s],
        s: Vec::new(),
        big_theta: None,
        plant_ok: true,
    }
}

fn controller_step(k: u64) -> ControllerStep {
    let s = sine(k);
    ControllerStep {
        step: k,
        downlink: (k % 4 != 1).then(|| Downlink {
            step: k - 1,
            x: vec![10.0 * s, 0.05 * s, 0.0, 0.0],
            u: vec![2.0 * s],
            s: Vec::new(),
        }),
        r: vec![3.0],
        command: Command::Input(vec![2.0 * s]),
        solve_us: 40.0,
        sent: true,
        feasible: true,
    }
}

/// Writes a log with `meta` and, per step, what `write` logs.
fn write_log(path: &Path, meta: &RunMeta, write: impl Fn(&mut RunLog, u64, u64)) {
    let mut log = RunLog::create(path, meta).unwrap();
    for k in 1..=STEPS {
        write(&mut log, k, k * PERIOD_NS);
    }
    log.finish().unwrap();
}

fn sim_meta() -> RunMeta {
    RunMeta::new("sim")
        .with("plant", "segway")
        .with("controller", "rg-rr")
        .with("period_s", "0.01")
}

#[test]
fn a_sim_log_draws_tracked_outputs_input_and_arrivals() {
    let log = tmp("sim.mcap");
    write_log(&log, &sim_meta(), |l, k, at| {
        l.write("/controller/step", at, &controller_step(k))
            .unwrap();
        l.write(
            "/link/uplink",
            at,
            &Arrival {
                step: k,
                arrived: !k.is_multiple_of(3),
            },
        )
        .unwrap();
        l.write("/actuator/tick", at, &tick(k)).unwrap();
        l.write("/plant/state", at, &plant_state(k)).unwrap();
        l.write(
            "/link/downlink",
            at,
            &Arrival {
                step: k,
                arrived: !k.is_multiple_of(4),
            },
        )
        .unwrap();
    });
    let png = tmp("sim.png");
    // Tracked output, tilt, voltage, input, arrivals.
    assert_eq!(plot_log_png(&png, &log).unwrap(), 5);
    check_png(&png, 5);
    // The signature `safeloop replay --plot` calls.
    plot_log(&png, &log).unwrap();
    check_png(&png, 5);
}

#[test]
fn a_plant_log_draws_the_true_state_outputs_and_input() {
    let log = tmp("plant.mcap");
    let meta = RunMeta::new("plant")
        .with("plant", "segway")
        .with("loop", "pre-stabilized")
        .with("period_ms", "10");
    write_log(&log, &meta, |l, k, at| {
        l.write("/plant/state", at, &plant_state(k)).unwrap();
    });
    let png = tmp("plant.png");
    // No arrivals in a plant log.
    assert_eq!(plot_log_png(&png, &log).unwrap(), 4);
    check_png(&png, 4);
}

#[test]
fn an_actuator_log_draws_the_measured_state_input_and_uplink() {
    let log = tmp("actuator.mcap");
    let meta = RunMeta::new("actuator").with("period_ms", "10");
    write_log(&log, &meta, |l, k, at| {
        l.write("/actuator/tick", at, &tick(k)).unwrap();
        l.write(
            "/link/uplink",
            at,
            &Arrival {
                step: k,
                arrived: !k.is_multiple_of(3),
            },
        )
        .unwrap();
    });
    let png = tmp("actuator.png");
    // No plant named: the state components, the input, the uplink.
    assert_eq!(plot_log_png(&png, &log).unwrap(), 3);
    check_png(&png, 3);

    // Without /link/uplink, the uplink is whether a tick had an uplink packet.
    let log = tmp("actuator-ticks.mcap");
    write_log(&log, &meta, |l, k, at| {
        l.write("/actuator/tick", at, &tick(k)).unwrap();
    });
    assert_eq!(plot_log_png(&png, &log).unwrap(), 3);
    check_png(&png, 3);
}

#[test]
fn a_controller_log_draws_what_it_received_and_sent() {
    let log = tmp("controller.mcap");
    let meta = RunMeta::new("controller")
        .with("plant", "segway")
        .with("controller", "mpc-tracking")
        .with("period_ms", "10")
        .with("period_s", "0.01");
    write_log(&log, &meta, |l, k, at| {
        l.write("/controller/step", at, &controller_step(k))
            .unwrap();
    });
    let png = tmp("controller.png");
    // Tracked output (as received) with the reference, input and command, the downlink.
    assert_eq!(plot_log_png(&png, &log).unwrap(), 3);
    check_png(&png, 3);
}

#[test]
fn a_log_without_drawable_topics_is_a_clear_error() {
    let log = tmp("events.mcap");
    let mut run = RunLog::create(&log, &RunMeta::new("controller")).unwrap();
    run.event(1, Level::Info, "started").unwrap();
    run.finish().unwrap();
    let png = tmp("events.png");
    let err = plot_log(&png, &log).unwrap_err();
    assert!(matches!(err, PlotError::Empty { .. }), "{err:?}");
    let msg = err.to_string();
    for part in [
        log.to_str().unwrap(),
        "nothing to draw",
        "/plant/state",
        "holds only /events",
    ] {
        assert!(msg.contains(part), "`{part}` missing from: {msg}");
    }
    assert!(
        !png.exists(),
        "no PNG is written when there is nothing to draw"
    );
}

#[test]
fn an_empty_or_missing_or_foreign_file_is_an_error_naming_it() {
    let png = tmp("bad.png");

    let empty = tmp("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let msg = plot_log(&png, &empty).unwrap_err().to_string();
    assert!(msg.contains(empty.to_str().unwrap()), "{msg}");
    assert!(
        msg.contains("no message") && msg.contains("cut short"),
        "{msg}"
    );

    let missing = tmp("missing.mcap");
    let err = plot_log(&png, &missing).unwrap_err();
    assert!(matches!(err, PlotError::Log(_)), "{err:?}");
    assert!(err.to_string().contains(missing.to_str().unwrap()), "{err}");

    let foreign = tmp("foreign.mcap");
    std::fs::write(&foreign, b"not a log at all").unwrap();
    let err = plot_log(&png, &foreign).unwrap_err();
    assert!(matches!(err, PlotError::Log(_)), "{err:?}");
    assert!(err.to_string().contains(foreign.to_str().unwrap()), "{err}");
}

#[test]
fn a_log_cut_short_draws_what_it_holds() {
    let log = tmp("cut.mcap");
    write_log(&log, &sim_meta(), |l, k, at| {
        l.write("/plant/state", at, &plant_state(k)).unwrap();
        l.write(
            "/link/uplink",
            at,
            &Arrival {
                step: k,
                arrived: !k.is_multiple_of(3),
            },
        )
        .unwrap();
    });
    // Cut the file mid-way, as a SIGKILL with a partial chunk would.
    let bytes = std::fs::read(&log).unwrap();
    std::fs::write(&log, &bytes[..bytes.len() * 2 / 3]).unwrap();
    // A chunk is written every 0.5 s of log time: most of the run is still readable.
    let contents = read_log(&log).unwrap();
    assert!(contents.truncated);
    assert!(!contents.messages.is_empty());
    let png = tmp("cut.png");
    let panels = plot_log_png(&png, &log).unwrap();
    check_png(&png, panels);
}
