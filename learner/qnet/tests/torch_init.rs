//! `dqn.init = "torch-default"` against torch itself: `tests/fixtures/torch_linear_init.json`
//! holds what `torch.nn.Linear` drew (torch 2.15, 200 layers of each shape, made by
//! `tests/fixtures/make_torch_linear_init.py` with the SB3 bench's torch). Our layers of the same
//! shapes, over 200 seeds, stay inside torch's bound, reach as far towards it as torch's draws,
//! and have their variance; glorot-uniform layers do not.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

use bpa_protocol::dqn_config::Init;
use bpa_qnet::{NetShape, QNet};

/// Every parameter's values, in the network's order (per layer: weight, bias).
struct Values(Vec<Vec<f32>>);

impl ModuleVisitor for Values {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().into_data().try_into_vec().unwrap());
    }
}

struct Drawn {
    min: f64,
    max: f64,
    var: f64,
    n: usize,
}

fn drawn(values: &[f32]) -> Drawn {
    let n = values.len();
    let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64;
    let var = values
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / (n - 1) as f64;
    Drawn {
        min: values.iter().fold(f64::MAX, |m, &v| m.min(f64::from(v))),
        max: values.iter().fold(f64::MIN, |m, &v| m.max(f64::from(v))),
        var,
        n,
    }
}

/// Layer k's weights and biases, pooled over `seeds` networks of `widths` built with `init`.
fn pooled(widths: &[usize], init: Init, seeds: u64) -> Vec<(Vec<f32>, Vec<f32>)> {
    let shape = NetShape::mlp(
        widths[0],
        widths[1..widths.len() - 1].to_vec(),
        widths[widths.len() - 1],
    );
    let mut layers = vec![(Vec::new(), Vec::new()); widths.len() - 1];
    for seed in 0..seeds {
        let mut v = Values(Vec::new());
        QNet::seeded_as(&shape, &Device::flex(), seed, init)
            .unwrap()
            .visit(&mut v);
        for (k, layer) in layers.iter_mut().enumerate() {
            layer.0.extend(&v.0[2 * k]);
            layer.1.extend(&v.0[2 * k + 1]);
        }
    }
    layers
}

#[test]
fn torch_default_layers_draw_as_torch_nn_linear_does() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/torch_linear_init.json");
    let fixture: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let torch = |fan_in: u64, fan_out: u64| {
        fixture["layers"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["fan_in"] == fan_in && l["fan_out"] == fan_out)
            .unwrap_or_else(|| panic!("{}: no {fan_in} → {fan_out}", path.display()))
            .clone()
    };
    let draws = fixture["draws"].as_u64().unwrap();
    for widths in [[4usize, 256, 256, 2], [4, 24, 24, 2]] {
        let ours = pooled(&widths, Init::TorchDefault, draws);
        let glorot = pooled(&widths, Init::GlorotUniform, 3);
        for (k, w) in widths.windows(2).enumerate() {
            let layer = torch(w[0] as u64, w[1] as u64);
            let bound = layer["bound"].as_f64().unwrap();
            assert!((bound - 1.0 / (w[0] as f64).sqrt()).abs() < 1e-12);
            for (part, values) in [("weight", &ours[k].0), ("bias", &ours[k].1)] {
                let t = &layer[part];
                let (t_min, t_max) = (t["min"].as_f64().unwrap(), t["max"].as_f64().unwrap());
                let t_var = t["var"].as_f64().unwrap();
                let t_n = t["n"].as_u64().unwrap() as usize;
                let d = drawn(values);
                let at = format!("{} → {} {part}", w[0], w[1]);
                assert_eq!(d.n, t_n, "{at}: as many draws as torch's");
                assert!(
                    d.min >= -bound && d.max <= bound,
                    "{at}: [{}, {}] outside ±{bound}",
                    d.min,
                    d.max
                );
                // As close to the bound as torch's own draws came (both are within a few
                // draws' spacing of it: 2·bound / n).
                let slack = 8.0 * bound / t_n as f64 + 1e-6;
                assert!(
                    d.max >= t_max - slack && -d.min >= -t_min - slack,
                    "{at}: ours reach [{}, {}], torch's [{t_min}, {t_max}]",
                    d.min,
                    d.max
                );
                // Uniform on ±b: variance b²/3, with a relative spread of √(0.8/n).
                let tolerance = 5.0 * (0.8 / t_n as f64).sqrt();
                let uniform = bound * bound / 3.0;
                for (who, var) in [("torch", t_var), ("ours", d.var)] {
                    assert!(
                        (var / uniform - 1.0).abs() < tolerance,
                        "{at}: {who}'s variance {var} against b²/3 = {uniform}"
                    );
                }
            }
            // The other initialiser starts its biases at zero: the checks above would fail it.
            assert!(glorot[k].1.iter().all(|&b| b == 0.0));
        }
    }
}
