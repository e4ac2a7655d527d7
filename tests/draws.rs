//! Per-instance draws of the arm, friction, noise and gains (docs/MODEL.md
//! §9.3, §9.5): each value from the rule written out here against the
//! counter generator, a drawn replicate equal bit for bit to the same study
//! with that replicate's values fixed, and runs.parquet's record of them.

use scara_mc::engine::{Backend, Engine};
use scara_mc::model::rng;
use scara_mc::runner::{RunOptions, run_study};
use scara_mc::study::{DRAWABLE, Study};

use crate::scratch;
use crate::support::{parse_study, refused_study};

/// Masses, an inertia, friction, σ, k2 and φ drawn (each kind of draw),
/// with bias faults so the noise, fault and detector all run.
const DRAWN: &str = r#"
[study]
seed = 77
replicates = 6
episode = 3.0
[plant]
masses = [{ uniform = [0.4, 0.6] }, { log_uniform = [0.2, 0.45] }, { uniform = [0.08, 0.12] }]
inertias = [0.02, { uniform = [0.024, 0.036] }, 0.05]
friction = { uniform = [0.0, 0.05] }
[noise]
sigma = [{ log_uniform = [1e-6, 1e-5] }, 1e-6, 1e-6]
[controller]
k2 = [{ one_of = [3.0, 4.0, 5.0] }, 4.0, 4.0]
phi = { uniform = [0.008, 0.012] }
[fault]
type = "bias"
joints = { one_of = [1, 2, 3] }
magnitude = 0.002
onset = { uniform = [1.0, 2.0] }
[residual]
weights = "builtin:increment"
"#;

fn parse(text: &str) -> Study {
    parse_study(text, "draws").unwrap_or_else(|e| panic!("{e}"))
}

fn refused(text: &str) -> String {
    refused_study(text, "draws")
}

fn path_of(name: &str) -> &'static scara_mc::study::Drawable {
    DRAWABLE.iter().find(|d| d.path == name).unwrap()
}

#[test]
fn every_drawn_value_follows_the_rule_on_its_own_channel() {
    let study = parse(DRAWN);
    let u = |key: u32, ch: u32| rng::uniform(77, key, rng::SETUP_STEP, ch);
    for r in 0..6 {
        let i = study.instance(r);
        let get = |name: &str| (path_of(name).get)(&i);
        let ch = |name: &str| path_of(name).channel;
        // MODEL.md §9.5, written out.
        assert_eq!(get("plant.masses.1"), 0.4 + (0.6 - 0.4) * u(r, ch("plant.masses.1")));
        let (lo, hi) = (0.2f64.ln(), 0.45f64.ln());
        assert_eq!(get("plant.masses.2"), (lo + (hi - lo) * u(r, ch("plant.masses.2"))).exp());
        assert_eq!(get("plant.inertias.2"), 0.024 + (0.036 - 0.024) * u(r, ch("plant.inertias.2")));
        for j in 1..=3 {
            let name = format!("plant.friction.{j}");
            assert_eq!(get(&name), 0.05 * u(r, ch(&name)), "{name}: one draw per joint");
        }
        let pick = ((u(r, ch("controller.k2.1")) * 3.0) as usize).min(2);
        assert_eq!(get("controller.k2.1"), [3.0, 4.0, 5.0][pick]);
        assert_eq!(i.gains.k2[1], 4.0);
        assert!((0.008..=0.012).contains(&i.gains.phi));
        assert!((1e-6..=1e-5).contains(&i.noise_sigma[0]) && i.noise_sigma[1] == 1e-6);
        // The controller's hold keeps the nominal m3 (the range's midpoint).
        assert_eq!(i.gains.m3_nominal, 0.5 * (0.08 + 0.12));
        assert_ne!(i.plant.m3, i.gains.m3_nominal);
    }
    let channels: Vec<u32> = DRAWABLE.iter().map(|d| d.channel).collect();
    let mut unique = channels.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), channels.len(), "each drawable field has its own channel");
    assert!(channels.iter().all(|&c| c > rng::DRAW_PAYLOAD), "the setup channels 0–3 keep their fields");
}

#[test]
fn draws_spread_over_their_range() {
    let text = DRAWN.replace("replicates = 6", "replicates = 4000");
    let study = parse(&text);
    let m1: Vec<f64> = (0..4000).map(|r| study.instance(r).plant.m1).collect();
    let mean = m1.iter().sum::<f64>() / 4000.0;
    // U(0.4, 0.6): mean 0.5, sd 0.2/√12; the mean of 4000 within 4 standard errors.
    let se = 0.2 / 12f64.sqrt() / 4000f64.sqrt();
    assert!((mean - 0.5).abs() < 4.0 * se, "mean {mean}");
    let mut k2 = [0; 3];
    for r in 0..4000 {
        k2[(study.instance(r).gains.k2[0] - 3.0) as usize] += 1;
    }
    // Each of three values with p = 1/3: within 4 sd of 4000/3.
    let sd = (4000.0f64 * (1.0 / 3.0) * (2.0 / 3.0)).sqrt();
    assert!(k2.iter().all(|&n| (n as f64 - 4000.0 / 3.0).abs() < 4.0 * sd), "{k2:?}");
}

/// The study with replicate `r`'s drawn values written in as fixed numbers
/// (and replicates = r + 1, so replicate r keeps its random-number key).
fn fixed_at(study: &Study, r: u32) -> String {
    let i = study.instance(r);
    let v = |name: &str| (path_of(name).get)(&i);
    let f = i.plant.friction;
    format!(
        r#"
[study]
seed = 77
replicates = {reps}
episode = 3.0
[plant]
masses = [{m1:?}, {m2:?}, {m3:?}]
inertias = [0.02, {i2:?}, 0.05]
friction = [{f0:?}, {f1:?}, {f2:?}]
[noise]
sigma = [{s1:?}, 1e-6, 1e-6]
[controller]
k2 = [{k2:?}, 4.0, 4.0]
phi = {phi:?}
[fault]
type = "bias"
joints = {{ one_of = [1, 2, 3] }}
magnitude = 0.002
onset = {{ uniform = [1.0, 2.0] }}
[residual]
weights = "builtin:increment"
"#,
        reps = r + 1,
        m1 = v("plant.masses.1"),
        m2 = v("plant.masses.2"),
        m3 = v("plant.masses.3"),
        i2 = v("plant.inertias.2"),
        f0 = f[0],
        f1 = f[1],
        f2 = f[2],
        s1 = v("noise.sigma.1"),
        k2 = v("controller.k2.1"),
        phi = v("controller.phi"),
    )
}

#[test]
fn a_drawn_replicate_with_a_fixed_quill_equals_its_fixed_twin_bit_for_bit() {
    // m1, m2, I2, friction, σ1, k2 and φ drawn; m3 fixed, since a drawn m3
    // (like g and the links) also sets the nominal model, which a fixed
    // twin cannot hold apart from the plant.
    let text = DRAWN.replace("{ uniform = [0.08, 0.12] }", "0.1");
    let drawn = parse(&text);
    let outcomes = Engine::CpuF64.run(&drawn.instances(), &drawn.context, &|_| {});
    for r in 0..6u32 {
        let fixed = parse(&fixed_at(&drawn, r));
        assert_eq!(fixed.instance(r).gains, drawn.instance(r).gains);
        let one = Engine::CpuF64.run(&[fixed.instance(r)], &fixed.context, &|_| {});
        let want = &outcomes[r as usize];
        assert_eq!(&one[0], want, "replicate {r}");
        assert!(want.rms_err_post[3].is_some() || want.diverged);
    }
}

#[test]
fn runs_parquet_records_each_drawn_value_under_its_field_path() {
    let dir = scratch("draws-record");
    std::fs::write(dir.join("study.toml"), DRAWN).unwrap();
    let study = Study::load(&dir.join("study.toml")).unwrap();
    let out = dir.join("out");
    let opts = RunOptions { threads: 1, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out.clone()) };
    run_study(&study, &opts).unwrap();
    let runs = scara_mc::results::table::read_parquet(&out.join("runs.parquet")).unwrap();
    let drawn: Vec<&str> = study.drawn_fields().iter().map(|d| d.path).collect();
    assert_eq!(
        drawn,
        [
            "plant.masses.1",
            "plant.masses.2",
            "plant.masses.3",
            "plant.inertias.2",
            "plant.friction.1",
            "plant.friction.2",
            "plant.friction.3",
            "noise.sigma.1",
            "controller.k2.1",
            "controller.phi"
        ]
    );
    for name in drawn {
        let col = scara_mc::results::table::f64_column(&runs, name).unwrap();
        let want: Vec<Option<f64>> = (0..6).map(|r| Some((path_of(name).get)(&study.instance(r)))).collect();
        assert_eq!(col, want, "{name}");
    }
    assert!(runs.column("plant.link_lengths.1").is_err(), "a fixed field gets no column");
}

#[test]
fn drawn_fields_are_checked_over_their_whole_range() {
    let e = refused("[study]\nseed = 1\n[plant]\nmasses = [0.5, { uniform = [-0.1, 0.3] }, 0.1]\n");
    assert!(e.contains("plant.masses.2") && e.contains("positive"), "{e}");
    let e = refused("[study]\nseed = 1\n[plant]\ncom_distances = [{ uniform = [0.4, 1.1] }, 0.5]\n");
    assert!(e.contains("plant.com_distances.1") && e.contains("every draw"), "{e}");
    let e = refused("[study]\nseed = 1\n[controller]\nk2 = { one_of = [] }\n");
    assert!(e.contains("controller.k2.1") && e.contains("no value"), "{e}");
    let e = refused("[study]\nseed = 1\n[noise]\nsigma = [0, { log_uniform = [0, 1e-5] }, 0]\n");
    assert!(e.contains("noise.sigma.2") && e.contains("log-uniform"), "{e}");
    let e = refused("[study]\nseed = 1\n[controller]\nphi = { uniform = [0.0, 0.01] }\n");
    assert!(e.contains("controller.phi"), "{e}");
}

#[test]
fn cells_that_draw_alike_are_partners_even_with_independent_cells() {
    use scara_mc::results::aggregate::fault_free_partners;
    let text = DRAWN.replace("replicates = 6", "replicates = 6\ncommon_random_numbers = false")
        + "[[case]]\nname = \"none\"\nfault.type = \"none\"\n[[case]]\nname = \"bias\"\n\
           [[case]]\nname = \"wider\"\nplant.masses = [{ uniform = [0.3, 0.7] }, { log_uniform = [0.2, 0.45] }, 0.1]\n";
    let study = parse(&text);
    // With keys by index, each cell's first replicate draws other masses.
    assert_ne!(study.instance(0).plant.m1, study.instance(6).plant.m1);
    let partners = fault_free_partners(&study);
    assert_eq!(partners[1], Some(0), "the bias cell draws as the fault-free one does");
    assert_eq!(partners[2], None, "another mass range is another arm");
}
