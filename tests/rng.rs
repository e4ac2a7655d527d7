use scara_mc::model::rng::{normal, philox4x32_10};

/// Known-answer vectors of Random123 (kat_vectors, philox4x32 10).
#[test]
fn philox_matches_random123_known_answers() {
    let cases: [([u32; 4], [u32; 2], [u32; 4]); 3] = [
        ([0; 4], [0; 2], [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]),
        ([u32::MAX; 4], [u32::MAX; 2], [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]),
        (
            [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344],
            [0xa4093822, 0x299f31d0],
            [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1],
        ),
    ];
    for (ctr, key, want) in cases {
        assert_eq!(philox4x32_10(ctr, key), want);
    }
}

#[test]
fn normal_stream_has_unit_moments_and_no_lag_one_correlation() {
    let n = 200_000u32;
    let xs: Vec<f64> = (0..n).map(|k| normal(99, 3, k, 0)).collect();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    let lag1 = xs.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (n - 1) as f64;
    let se = 1.0 / (n as f64).sqrt();
    assert!(mean.abs() < 4.0 * se, "mean {mean}");
    assert!((var - 1.0).abs() < 4.0 * 2f64.sqrt() * se, "variance {var}");
    assert!(lag1.abs() < 4.0 * se, "lag-1 correlation {lag1}");
    // Different instances and channels give different numbers.
    assert_ne!(normal(99, 3, 0, 0), normal(99, 4, 0, 0));
    assert_ne!(normal(99, 3, 0, 0), normal(99, 3, 0, 1));
    assert_ne!(normal(99, 3, 0, 0), normal(98, 3, 0, 0));
}
