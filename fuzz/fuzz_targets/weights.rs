//! Fuzzes weight loading: safetensors bytes loaded strictly into an MLP and a GRU, and through
//! the nn.Sequential name map; never a panic, and a failed load leaves the model unchanged.
#![no_main]

use excavo_nn::layers::{GruConfig, MlpConfig};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(st) = safetensors::SafeTensors::deserialize(data) else { return };
    let mut rng = excavo_nn::rng_from_seed(0);
    let mut mlp = MlpConfig::relu(6, &[8, 8], 3).init(&mut rng).unwrap();
    let before = excavo_nn::io::state_dict(&mlp);
    if excavo_nn::io::load_from(&mut mlp, &st, "").is_err() {
        assert_eq!(excavo_nn::io::state_dict(&mlp), before);
    }
    let names = mlp.sequential_names();
    let key = |n: &str| names.get(n).cloned().unwrap_or_else(|| n.to_string());
    let _ = excavo_nn::io::load_mapped(&mut mlp, &st, &key, &|_| true);
    let mut gru = GruConfig { input: 3, hidden: 4 }.init(&mut rng);
    let _ = excavo_nn::io::load_from(&mut gru, &st, "");
});
