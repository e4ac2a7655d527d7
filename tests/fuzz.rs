//! Hardened inputs: the study parser and the weights loader, fed thousands
//! of deterministic mutations of the shipped files (byte flips, cuts,
//! repeats and hostile tokens), never panic, and every refusal names the
//! file, the field and the reason.

use rand::{RngExt, SeedableRng, rngs::StdRng};

use scara_mc::model::mlp::{ClassifierWeights, PredictorWeights};
use scara_mc::study::Study;

use crate::{repo, scratch};

const TOKENS: [&str; 24] = [
    "-1",
    "0",
    "1e309",
    "-1e309",
    "nan",
    "inf",
    "4294967295",
    "18446744073709551616",
    "\"x\"",
    "[",
    "]",
    "{",
    "}",
    "=",
    "\n",
    ",",
    "[[case]]\n",
    "[sweep]\n",
    "detector.h = [0, 1]\n",
    "replicates = 4294967295\n",
    "episode = 1e9\n",
    "{ uniform = [1.0, 0.0] }",
    "{ log_uniform = [0.0, 1.0] }",
    "\u{1F916}",
];

fn mutate(rng: &mut StdRng, text: &str) -> String {
    let mut b: Vec<u8> = text.as_bytes().to_vec();
    for _ in 0..rng.random_range(1..4) {
        if b.is_empty() {
            b.extend_from_slice(b"x");
        }
        let at = rng.random_range(0..b.len());
        match rng.random_range(0..5) {
            0 => b[at] = rng.random_range(32..127),
            1 => {
                let end = (at + rng.random_range(1..40)).min(b.len());
                b.drain(at..end);
            }
            2 => {
                let end = (at + rng.random_range(1..40)).min(b.len());
                let piece = b[at..end].to_vec();
                b.splice(at..at, piece);
            }
            3 => {
                let t = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                b.splice(at..at, t.iter().copied());
            }
            _ => b.truncate(at),
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

#[test]
fn the_study_parser_never_panics_and_names_the_field() {
    let studies = repo().join("studies");
    let mut seeds: Vec<String> = std::fs::read_dir(&studies)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml") && p.file_name().unwrap() != "training.toml")
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    seeds.push(crate::parity::MIXED.to_string());
    let mut rng = StdRng::seed_from_u64(99);
    let (mut refused, mut accepted) = (0, 0);
    for i in 0..3000 {
        let text = mutate(&mut rng, &seeds[i % seeds.len()]);
        let result = std::panic::catch_unwind(|| Study::from_text(&text, "fuzz.toml", &studies, "fuzz"));
        match result {
            Err(_) => panic!("the parser panicked on:\n{text}"),
            Ok(Ok(study)) => {
                accepted += 1;
                assert!(study.instance_count() > 0);
            }
            Ok(Err(e)) => {
                refused += 1;
                let msg = e.to_string();
                assert!(msg.starts_with("fuzz.toml: ") && msg.contains("field `"), "{msg}\nfor:\n{text}");
                let reason = msg.rsplit("`: ").next().unwrap_or("");
                assert!(reason.len() > 5, "no reason in {msg}");
            }
        }
    }
    eprintln!("3000 mutated studies: {refused} refused with a field and a reason, {accepted} accepted");
    assert!(refused > 1000 && accepted > 100, "the mutations should hit both sides");
}

#[test]
fn the_weights_loader_never_panics_and_names_the_field() {
    let dir = scratch("fuzz_weights");
    let sources = [
        ("predictor", scara_mc::study::BUILTIN_ABSOLUTE),
        ("predictor", scara_mc::study::BUILTIN_INCREMENT),
        ("classifier", scara_mc::study::BUILTIN_CLASSIFIER),
    ];
    let mut rng = StdRng::seed_from_u64(7);
    let path = dir.join("w.json");
    let (mut refused, mut named) = (0, 0);
    for i in 0..1500 {
        let (kind, text) = sources[i % sources.len()];
        // Mutate near the start as often as anywhere: the header and shapes live there.
        let cut = if rng.random_bool(0.5) { text.len().min(4000) } else { text.len() };
        let mutated = mutate(&mut rng, &text[..cut]) + &text[cut..];
        std::fs::write(&path, &mutated).unwrap();
        let result = std::panic::catch_unwind(|| match kind {
            "predictor" => PredictorWeights::load(&path).err().map(|e| e.to_string()),
            _ => ClassifierWeights::load(&path).err().map(|e| e.to_string()),
        });
        match result {
            Err(_) => panic!("the loader panicked on:\n{mutated}"),
            Ok(None) => {}
            Ok(Some(msg)) => {
                refused += 1;
                // One shape for every refusal: the file, then the field.
                assert!(msg.starts_with(&format!("{}: field `", path.display())), "{msg}");
                named += !msg.contains("field `(syntax)`") as usize;
            }
        }
    }
    eprintln!("1500 mutated weights files: {refused} refused, {named} of them naming a field (the rest: not JSON)");
    assert!(refused > 500);
}
