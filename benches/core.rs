//! Speed of the pure core: one controller step, one plant step, and the
//! paper's whole sweep (4 cases x 4 omegas x 420 s at 30 Hz).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use quadapt::config::{embedded, Profile};
use quadapt::core::control::{Controller, ControllerCase, ControllerConfig, Predictor, StepFlags};
use quadapt::core::frames::Vec4;
use quadapt::core::model::Xi;
use quadapt::core::model::{ModelGains, VehicleState};
use quadapt::core::plant::{Integrator, Plant, PlantConfig};
use quadapt::core::trajectory::Trajectory;
use quadapt::log::{push_csv_row, LogRow};
use quadapt::plot::{lttb, Decimator};
use quadapt::sim::{sweep, RunSpec};
use std::path::Path;

fn controller_step(c: &mut Criterion) {
    let traj = Trajectory::paper_figure8(1.0);
    let reference = traj.sample(3.0);
    let state = VehicleState {
        pose: Vec4::new(0.3, 1.2, 0.9, 0.1),
        vel_body: Vec4::new(0.5, -0.2, 0.1, 0.05),
    };
    // The autopilot profiles' default: world frame, composite estimator
    // (eq. 23 plus four two-parameter least-squares steps); and the same
    // with the shipped PX4 config's prediction: the model predictor over
    // 0.2 s horizontally (six held commands at 30 Hz).
    let x500 = Profile::parse(embedded::PX4_X500, Path::new("px4-x500.toml")).expect("shipped profile");
    let mut predicting = x500.controller_config(ControllerCase::Adaptive);
    predicting.predict_s = [0.2, 0.2, 0.0, 0.0];
    predicting.predictor = Predictor::Model;
    // And with the least squares' own estimate (config/px4-sitl.toml's
    // `rls.gradient_relax_s`).
    let mut own_estimate = predicting;
    own_estimate.adaptation.rls.gradient_relax_s = 5.0;
    let cases = [
        ("controller_step_adaptive", ControllerConfig::paper(ControllerCase::Adaptive)),
        ("controller_step_fixed", ControllerConfig::paper(ControllerCase::Fixed)),
        ("controller_step_composite_world", x500.controller_config(ControllerCase::Adaptive)),
        ("controller_step_composite_world_model_predictor", predicting),
        ("controller_step_composite_world_model_predictor_own_estimate", own_estimate),
    ];
    for (name, cfg) in cases {
        let mut ctl = Controller::new(cfg);
        c.bench_function(name, |b| {
            b.iter(|| {
                black_box(ctl.step(
                    black_box(1.0 / 30.0),
                    black_box(&state),
                    black_box(&reference),
                    StepFlags::default(),
                ))
            })
        });
    }
    c.bench_function("trajectory_sample_figure8", |b| b.iter(|| black_box(traj.sample(black_box(12.3)))));
}

fn autopilot_step(c: &mut Criterion) {
    use quadapt::core::autopilot::{AutopilotParams, AutopilotVehicle, Setpoint};
    // PX4 SIH's response per axis (sitl/px4-sih.toml): a delay per axis.
    let px4_sih = AutopilotParams {
        delay_s: [0.2, 0.2, 0.0, 0.35],
        ..AutopilotParams::PX4
    };
    for (name, params) in [
        ("autopilot_step_px4_4ms", AutopilotParams::PX4),
        ("autopilot_step_px4_delay_per_axis_4ms", px4_sih),
        ("autopilot_step_ardupilot_4ms", AutopilotParams::ARDUPILOT),
    ] {
        let mut v = AutopilotVehicle::new(params, [0.0, 0.0, 2.0, 0.0], false);
        v.set_setpoint(Setpoint::velocity([1.0, 0.5, 0.1], 0.2, Some([0.3, 0.0, 0.0])));
        c.bench_function(name, |b| b.iter(|| v.step(black_box(1.0 / 250.0), black_box([0.0; 3]))));
    }
}

fn plant_step(c: &mut Criterion) {
    let u = Vec4::new(0.2, -0.1, 0.05, 0.3);
    let mut exact = Plant::new(PlantConfig::ideal(ModelGains::ARDRONE2, [0.0, 0.0, 1.0, 0.0]));
    c.bench_function("plant_step_exact_33ms", |b| {
        b.iter(|| exact.step(black_box(&u), black_box(1.0 / 30.0)))
    });
    let mut cfg = PlantConfig::ideal(ModelGains::ARDRONE2, [0.0, 0.0, 1.0, 0.0]);
    cfg.integrator = Integrator::Rk4;
    cfg.substeps = 1;
    let mut rk = Plant::new(cfg);
    c.bench_function("plant_substep_rk4", |b| b.iter(|| rk.step(black_box(&u), black_box(1.0 / 300.0))));
}

fn paper_sweep(c: &mut Criterion) {
    let profile = Profile::parse(embedded::PAPER_SIM, Path::new("paper-sim.toml")).expect("shipped profile");
    let specs: Vec<RunSpec> = ControllerCase::ALL
        .iter()
        .flat_map(|&case| {
            [0.25, 0.5, 0.75, 1.0].map(|omega| RunSpec {
                case,
                omega,
                duration_s: 420.0,
            })
        })
        .collect();
    let mut g = c.benchmark_group("sweep");
    g.sample_size(20);
    g.bench_function("paper_sweep_16x420s_parallel", |b| {
        b.iter(|| black_box(sweep(&profile, &specs, false, 0, &|_| {})))
    });
    g.bench_function("paper_sweep_16x420s_one_thread", |b| {
        b.iter(|| black_box(sweep(&profile, &specs, false, 1, &|_| {})))
    });
    g.finish();
}

/// One `log.csv` row (26 fixed-precision numbers) and one figure's worth of
/// decimation: the output side of `quadapt sim`.
fn output(c: &mut Criterion) {
    let row = LogRow {
        t: 123.4667,
        pose: Vec4::new(1.234567, -2.5, 0.75, 0.031),
        reference: Vec4::new(1.3, -2.45, 0.8, 0.0),
        vel_body: Vec4::new(0.51, -0.02, 0.003, -0.4),
        u: Vec4::new(0.2, -0.1, 0.05, 0.3),
        xi: Xi::from([0.0679, 0.1605, 0.3774, 0.4202, 0.019, 0.0851, 0.9736, 0.6387]),
        e: 0.0451,
        truth: None,
    };
    let mut buf = Vec::with_capacity(1 << 16);
    c.bench_function("csv_row_26_fields", |b| {
        b.iter(|| {
            buf.clear();
            push_csv_row(&mut buf, black_box(&row));
            black_box(buf.len())
        })
    });
    let series: Vec<(f64, f64)> = (0..12_600).map(|k| (k as f64 / 30.0, (k as f64 * 0.01).sin())).collect();
    c.bench_function("lttb_12600_to_1200", |b| b.iter(|| black_box(lttb(black_box(&series), 1200))));
    c.bench_function("decimator_12600_samples", |b| {
        b.iter(|| {
            let mut d = Decimator::with_expected(12_600);
            for &(x, y) in &series {
                d.push(x, y);
            }
            black_box(d.points(1200))
        })
    });
}

criterion_group!(benches, controller_step, autopilot_step, plant_step, paper_sweep, output);
criterion_main!(benches);
