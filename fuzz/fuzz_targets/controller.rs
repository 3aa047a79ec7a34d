//! The controller evaluation on arbitrary finite and non-finite inputs, for n = 2 and 3 and
//! all three directions: a value or a typed fault, never a panic.
#![no_main]
use ftafc::{ControllerState, Design, Direction};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let f: Vec<f64> = data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    if f.len() < 14 {
        return;
    }
    let n = if f[0].is_sign_negative() { 3 } else { 2 };
    let dir = [Direction::Positive, Direction::Negative, Direction::Unknown][(data[0] % 3) as usize];
    let d = Design::builder(n)
        .performance(0.2, 1.0, 0.1, 1.0)
        .constraints(&[3.0, 20.0, 400.0][..n])
        .gains(&vec![1.0; n])
        .a(&vec![1.0; n])
        .beta(&vec![1.0; n])
        .sigma(&vec![1.0; n])
        .direction(dir)
        .build()
        .unwrap();
    let t = f[1];
    let x = &f[2..2 + n];
    let yd = &f[5..6 + n];
    let th = &f[10..10 + n];
    let st = ControllerState::from_raw(th, f[13]);
    if let Ok(o) = d.evaluate(t, x, yd, &st) {
        assert!(o.u.is_finite());
    }
    let _ = d.virtual_control(1, &f[..6]);
    let _ = d.virtual_control_gradient(1, &f[..6]);
});
