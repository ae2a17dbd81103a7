//! Test support: reading the Keras traces of `tests/fixtures/` (see its README) into our networks
//! and comparing weights with them, for the optimiser tests (`nadam`) and the `keras-fit` test
//! (`dqn`).

use std::path::PathBuf;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use serde::Deserialize;

use bpa_qnet::{NetShape, QNet};

/// Each weight within a relative 1e-5 of Keras's, or within 1e-4 of one step's size
/// (`learning_rate · 1e-4` = 1e-6) for weights near zero: float32 rounds differently in
/// TensorFlow and in burn, and Adam-like steps divide by √v̂, which magnifies the rounding of
/// small gradients (an exact f64 computation of Keras's formulas lands as far from Keras's own
/// numbers as we do). A wrong schedule or moment is off by 1e-3 and more.
pub const RELATIVE: f32 = 1e-5;
pub const ABSOLUTE: f32 = 1e-6;

/// One Dense layer as the fixtures store it.
#[derive(Deserialize)]
pub struct Layer {
    /// `[inputs][units]`
    pub kernel: Vec<Vec<f32>>,
    pub bias: Vec<f32>,
}

impl Layer {
    fn flat(&self) -> (Vec<f32>, [usize; 2]) {
        let inputs = self.kernel.len();
        let units = self.kernel.first().map_or(0, Vec::len);
        (self.kernel.concat(), [inputs, units])
    }
}

/// The fixture `env` names, or `tests/fixtures/<default>`, parsed; panics naming the file and
/// the variable to set.
pub fn read<T: for<'de> Deserialize<'de>>(env: &str, default: &str) -> (PathBuf, T) {
    let path: PathBuf = match std::env::var_os(env) {
        Some(p) => p.into(),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures")
            .join(default),
    };
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} ({env} names another)", path.display()));
    let fixture = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{}: not the fixture's format: {e}", path.display()));
    (path, fixture)
}

/// The MLP of `layers`, with their weights, on `device`.
pub fn network(layers: &[Layer], device: &Device) -> QNet {
    let widths: Vec<usize> = layers.iter().map(|l| l.flat().1[1]).collect();
    let inputs = layers[0].flat().1[0];
    let shape = NetShape::mlp(
        inputs,
        widths[..widths.len() - 1].to_vec(),
        widths[widths.len() - 1],
    );
    QNet::seeded(&shape, device, 0)
        .unwrap()
        .map(&mut Load(layers.iter(), None))
}

/// Sets a network's weights to the fixture's layers.
struct Load<'a>(std::slice::Iter<'a, Layer>, Option<&'a Layer>);

impl ModuleMapper for Load<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let device = tensor.device();
        let values = if D == 2 {
            let layer = self.0.next().expect("a layer per kernel");
            self.1 = Some(layer);
            let (v, shape) = layer.flat();
            assert_eq!(tensor.dims().to_vec(), shape.to_vec(), "kernel shape");
            v
        } else {
            self.1
                .take()
                .expect("a kernel before its bias")
                .bias
                .clone()
        };
        let loaded =
            Tensor::<D>::from_data(TensorData::new(values, tensor.shape()), &device).require_grad();
        Param::from_mapped_value(id, loaded, mapper)
    }
}

/// Every weight tensor of the network, flattened, in visiting order.
struct Read(Vec<Vec<f32>>);

impl ModuleVisitor for Read {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(
            param
                .val()
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32 weights"),
        );
    }
}

/// Every weight of `net`, tensor by tensor in visiting order.
pub fn weights(net: &QNet) -> Vec<Vec<f32>> {
    let mut read = Read(Vec::new());
    net.visit(&mut read);
    read.0
}

/// Panics at the first weight of `net` that is not within [`RELATIVE`] / [`ABSOLUTE`] of
/// Keras's `after`, naming `what` (the step or call).
pub fn assert_matches(net: &QNet, after: &[Layer], what: &str) {
    let ours = weights(net);
    let keras: Vec<Vec<f32>> = after
        .iter()
        .flat_map(|l| [l.flat().0, l.bias.clone()])
        .collect();
    assert_eq!(ours.len(), keras.len(), "one tensor per Keras variable");
    for (i, (a, b)) in ours.iter().zip(&keras).enumerate() {
        assert_eq!(a.len(), b.len(), "{what}, variable {i}: size");
        for (j, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= RELATIVE * q.abs() + ABSOLUTE,
                "{what}, variable {i}, weight {j}: {p} against Keras's {q}"
            );
        }
    }
}

/// Rows as a `[rows, cols]` tensor.
pub fn tensor_of(rows: &[Vec<f32>], device: &Device) -> Tensor<2> {
    let cols = rows.first().map_or(0, Vec::len);
    Tensor::from_data(TensorData::new(rows.concat(), [rows.len(), cols]), device)
}
