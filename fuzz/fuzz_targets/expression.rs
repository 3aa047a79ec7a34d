//! The expression parser and evaluator (values, dual numbers, reference jets) on arbitrary
//! text and inputs.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let x = f64::from_le_bytes(data[..8].try_into().unwrap());
    if let Ok(src) = std::str::from_utf8(&data[8..]) {
        let names = vec!["t".to_string(), "x1".to_string(), "x2".to_string()];
        let consts = vec![("m".to_string(), 0.5)];
        let sym = ftafc::expr::Symbols { variables: &names, constants: &consts };
        if let Ok(e) = ftafc::expr::Expr::parse(src, &sym) {
            let _ = e.eval(&[x, x, -x]);
            let d = num_dual::Dual64::new(x, 1.0);
            let _ = e.eval(&[d, d, -d]);
            let mut out = [0.0; 6];
            e.time_derivatives(0, 3, x, &mut out);
        }
    }
});
