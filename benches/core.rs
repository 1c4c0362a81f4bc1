//! Speed of the pure core: one controller step, one plant step, and the
//! paper's whole sweep (4 cases x 4 omegas x 420 s at 30 Hz).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use quadapt::config::{embedded, Profile};
use quadapt::control::{Controller, ControllerCase, ControllerConfig, StepFlags};
use quadapt::frames::Vec4;
use quadapt::model::{ModelGains, VehicleState};
use quadapt::plant::{Integrator, Plant, PlantConfig};
use quadapt::sim::{sweep, RunSpec};
use quadapt::trajectory::Trajectory;
use std::path::Path;

fn controller_step(c: &mut Criterion) {
    let traj = Trajectory::paper_figure8(1.0);
    let reference = traj.sample(3.0);
    let state = VehicleState {
        pose: Vec4::new(0.3, 1.2, 0.9, 0.1),
        vel_body: Vec4::new(0.5, -0.2, 0.1, 0.05),
    };
    let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
    c.bench_function("controller_step_adaptive", |b| {
        b.iter(|| {
            black_box(ctl.step(
                black_box(1.0 / 30.0),
                black_box(&state),
                black_box(&reference),
                StepFlags::default(),
            ))
        })
    });
    let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Fixed));
    c.bench_function("controller_step_fixed", |b| {
        b.iter(|| {
            black_box(ctl.step(
                black_box(1.0 / 30.0),
                black_box(&state),
                black_box(&reference),
                StepFlags::default(),
            ))
        })
    });
    c.bench_function("trajectory_sample_figure8", |b| b.iter(|| black_box(traj.sample(black_box(12.3)))));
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

criterion_group!(benches, controller_step, plant_step, paper_sweep);
criterion_main!(benches);
