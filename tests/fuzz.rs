//! Bounded fuzzing (proptest; a few hundred cases per target, seconds in CI): scene text
//! with random edits, random `--set` strings, random and damaged snapshot and checkpoint
//! bytes. Whatever the input, foamdem answers with a value or an error: never a panic,
//! never a hang, and a damaged file is never taken for a good one.

use proptest::prelude::*;
use std::path::Path;

const SCENES: &[&str] = &[
    include_str!("../scenes/default.toml"),
    include_str!("../scenes/granular_gas.toml"),
    include_str!("../scenes/polydisperse.toml"),
    include_str!("../scenes/settling_column.toml"),
];

/// Keep every resolved scene small: the limit bounds what any random count can ask for.
fn small_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: set once, before any scene of this test binary is resolved
    ONCE.call_once(|| unsafe { std::env::set_var("FOAMDEM_MEMORY_LIMIT", "64M") });
}

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig { cases, failure_persistence: None, ..ProptestConfig::default() }
}

/// Numbers, strings and arrays that scenes hold, and the edge values of each.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:e}")),
        any::<i64>().prop_map(|v| v.to_string()),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("0".to_string()),
        Just("1e308".to_string()),
        Just("1e-308".to_string()),
        "[a-z\"\\[\\]{}=., 0-9-]{0,24}",
        (any::<f64>(), any::<f64>(), any::<f64>()).prop_map(|(a, b, c)| format!("[{a:e}, {b:e}, {c:e}]")),
    ]
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("particles.count"),
        Just("particles.volume_fraction"),
        Just("particles.diameter"),
        Just("particles.distribution"),
        Just("domain.size_in_diameters"),
        Just("domain.periodic"),
        Just("time.dem_step_fraction"),
        Just("time.duration_tstar"),
        Just("time.steps"),
        Just("coupling.cells"),
        Just("coupling.cell_size_in_diameters"),
        Just("coupling.fluid_step"),
        Just("fluid"),
        Just("contact.restitution"),
        Just("output.directory"),
        Just("filter.filters"),
        Just("a.b.c"),
    ]
    .prop_map(String::from)
}

/// A resolved scene may be asked for its summary and memory estimate without panicking;
/// returns whether it resolved (so a target can show it reaches the resolvers at all).
fn exercise(r: Result<foamdem::scene::Scene, foamdem::scene::SceneError>) -> bool {
    match r {
        Ok(s) => {
            let _ = s.summary();
            assert!(s.memory_estimate().total() <= 64.0 * 1024.0 * 1024.0 + 1.0);
            true
        }
        Err(e) => {
            assert!(!e.to_string().is_empty());
            false
        }
    }
}

/// Values of `key = value` lines of a scene (byte ranges), the places a value edit goes.
fn value_spans(text: &str) -> Vec<std::ops::Range<usize>> {
    let mut spans = Vec::new();
    let mut at = 0;
    for line in text.split_inclusive('\n') {
        if let Some(eq) = line.find(" = ") {
            let start = at + eq + 3;
            let end = at + line.find(" #").unwrap_or(line.trim_end().len()).max(eq + 3);
            if end > start {
                spans.push(start..end);
            }
        }
        at += line.len();
    }
    spans
}

static RESOLVED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

proptest! {
    #![proptest_config(config(300))]

    #[test]
    fn scene_text_with_random_edits(scene in 0..SCENES.len(), at in any::<prop::sample::Index>(), cut in 0usize..12, insert in "[ -~\n]{0,12}") {
        small_memory();
        let text = SCENES[scene];
        let mut i = at.index(text.len());
        while !text.is_char_boundary(i) { i -= 1; }
        let mut j = (i + cut).min(text.len());
        while !text.is_char_boundary(j) { j -= 1; }
        let edited = format!("{}{}{}", &text[..i], insert, &text[j..]);
        exercise(foamdem::scene::from_str(&edited, Path::new("fuzz.toml"), &[]));
    }

    #[test]
    fn scene_values_replaced(scene in 0..SCENES.len(), which in any::<prop::sample::Index>(), v in value()) {
        small_memory();
        let text = SCENES[scene];
        let spans = value_spans(text);
        let r = spans[which.index(spans.len())].clone();
        let edited = format!("{}{}{}", &text[..r.start], v, &text[r.end..]);
        if exercise(foamdem::scene::from_str(&edited, Path::new("fuzz.toml"), &[])) {
            RESOLVED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }

    #[test]
    fn random_overrides(scene in 0..SCENES.len(), sets in prop::collection::vec((key(), value()), 1..4)) {
        small_memory();
        let sets: Vec<String> = sets.into_iter().map(|(k, v)| format!("{k}={v}")).collect();
        exercise(foamdem::scene::from_str(SCENES[scene], Path::new("fuzz.toml"), &sets));
    }
}

proptest! {
    #![proptest_config(config(200))]

    #[test]
    fn snapshot_bytes(particles in 1usize..60, flip in any::<prop::sample::Index>(), bit in 0u8..8, junk in prop::collection::vec(any::<u8>(), 0..200)) {
        use foamdem::io::snapshot::Snapshot;
        let s = foamdem::bench::filter::synthetic_snapshot(particles, [2, 4, 2], 7);
        let good = s.to_bytes();
        prop_assert_eq!(Snapshot::from_bytes(&good).unwrap(), s);
        let mut bad = good.clone();
        let k = flip.index(bad.len());
        bad[k] ^= 1 << bit;
        prop_assert!(Snapshot::from_bytes(&bad).is_err(), "flipped bit {} of byte {} accepted", bit, k);
        let _ = Snapshot::from_bytes(&junk);
        let mut prefixed = foamdem::io::snapshot::MAGIC.to_vec();
        prefixed.extend_from_slice(&junk);
        let _ = Snapshot::from_bytes(&prefixed);
    }

    #[test]
    fn sealed_bytes(payload in prop::collection::vec(any::<u8>(), 0..400), flip in any::<prop::sample::Index>(), bit in 0u8..8, cut in 0usize..30) {
        use foamdem::io::sealed;
        let p = Path::new("checkpoint.bin");
        let good = sealed::seal(b"FDCHECK3", &payload);
        prop_assert_eq!(sealed::unseal(&good, b"FDCHECK3", p, "checkpoint").unwrap(), &payload[..]);
        let mut bad = good.clone();
        let k = flip.index(bad.len());
        bad[k] ^= 1 << bit;
        prop_assert!(sealed::unseal(&bad, b"FDCHECK3", p, "checkpoint").is_err());
        let short = &good[..good.len().saturating_sub(cut + 1)];
        prop_assert!(sealed::unseal(short, b"FDCHECK3", p, "checkpoint").is_err());
    }
}

/// The value edits reach the resolvers: a fair share of them resolve to a scene (the rest
/// are refused), so the targets above test resolution, not only the TOML parser.
#[test]
fn value_edits_reach_the_resolvers() {
    small_memory();
    let mut resolved = 0;
    let mut total = 0;
    for text in SCENES {
        for r in value_spans(text) {
            let original = &text[r.clone()];
            // the same value written another way: still a valid scene
            let same = match original.parse::<f64>() {
                Ok(x) if original.contains('.') || original.contains('e') => format!("{x:e}"),
                _ => original.to_string(),
            };
            let edited = format!("{}{}{}", &text[..r.start], same, &text[r.end..]);
            total += 1;
            resolved += exercise(foamdem::scene::from_str(&edited, Path::new("fuzz.toml"), &[])) as usize;
        }
    }
    assert_eq!(resolved, total, "rewriting a value in exponent form changed whether a shipped scene resolves");
    assert!(total > 60, "only {total} values found");
}

/// Random bytes behind a checkpoint's seal: the decoder refuses them without panicking.
#[test]
fn checkpoint_payloads_that_are_not_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.bin");
    let mut rng = 0x9e3779b97f4a7c15u64;
    for len in [0usize, 3, 4, 8, 64, 1000] {
        let mut payload: Vec<u8> = (0..len)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                rng as u8
            })
            .collect();
        if len >= 4 {
            payload[..4].copy_from_slice(&3u32.to_le_bytes()); // the right version, garbage after it
        }
        std::fs::write(&path, foamdem::io::sealed::seal(b"FDCHECK3", &payload)).unwrap();
        let e = foamdem::pipeline::read_checkpoint(&path).err().expect("garbage accepted as a checkpoint").to_string();
        assert!(e.contains("checkpoint.bin"), "{e}");
    }
}
