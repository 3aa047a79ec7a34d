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
    0x4323_030d_d1c1_8cf8,
    0x6f07_f2c8_754f_9311,
    0xa6f6_d806_8392_ea02,
    0x4080_c838_b00e_6027,
    0x1e0f_12c8_598f_c455,
    0x52ed_fc4c_5094_a557,
    0xa974_2373_d6dd_700b,
    0x9fbb_34bd_f55b_93ed,
];
