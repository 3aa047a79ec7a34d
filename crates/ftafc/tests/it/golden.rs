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
    0xacc7_b314_a34a_2568,
    0xbd86_384d_00b8_c9be,
    0x787d_22fd_0f91_6d8f,
    0xbb16_142e_6027_0aac,
    0xac9f_ce14_6701_cff1,
    0xb23e_7a19_d706_3bcf,
    0x64f9_be34_4abf_412e,
    0xadab_7375_1d25_4976,
];
