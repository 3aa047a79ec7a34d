//! The trajectories of every bundled example, byte for byte: a restructuring or a cleanup
//! that changes a single digit of `trajectory.csv` fails here. The hashes were taken before the
//! library was laid out in folders (and agree with that build's `ftafc run`); a change that is
//! meant to move the numbers updates them, and says why in its commit.

use crate::common::example;

/// FNV-1a, 64 bits.
fn fnv(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn every_bundled_example_gives_the_same_trajectory_bytes() {
    let golden: [(&str, u64); 8] = [
        ("paper-example-1.toml", GOLDEN[0]),
        ("paper-example-2.toml", GOLDEN[1]),
        ("paper-example-1-expr.toml", GOLDEN[2]),
        ("negative-direction.toml", GOLDEN[3]),
        ("unknown-direction.toml", GOLDEN[4]),
        ("third-order.toml", GOLDEN[5]),
        ("sampled-1khz.toml", GOLDEN[6]),
        ("fourth-order.toml", GOLDEN[7]),
    ];
    let mut bad = Vec::new();
    for (name, want) in golden {
        let s = example(name);
        let t = s.simulate().unwrap();
        let got = fnv(&ftafc::output::csv(&t));
        if got != want {
            bad.push(format!("{name}: {got:#018x}, expected {want:#018x}"));
        }
    }
    assert!(
        bad.is_empty(),
        "trajectory.csv changed:\n{}",
        bad.join("\n")
    );
}

const GOLDEN: [u64; 8] = [
    0xd3f7_5628_81d8_d903,
    0x471e_40a4_6020_b5bf,
    0x7a92_8388_b36c_e896,
    0x131a_ea82_a1ef_33c1,
    0x0f31_b7e8_b29f_cf25,
    0x88eb_a02b_3a36_eddc,
    0x4d6f_94bd_b707_751a,
    0x592f_b2d1_c39a_1902,
];
