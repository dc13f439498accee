//! excavo-nn: the neural-network core that every learned part of excavo runs on.
//!
//! It will hold dense f32 tensors on faer with reverse-mode gradients, the layers the three papers
//! use (Linear, BatchNorm1d, activations, a small Conv2d image encoder, GRU, additive attention),
//! the models built from them (zhu-rocks' multimodal seq2seq dynamics and its feed-forward
//! baseline, plain MLPs for actuator models, policies, values and Q-functions), losses, Adam/SGD,
//! a batched no-tape inference path for planning, and safetensors weights with PyTorch's names.
//!
//! **Never depends on** another excavo crate, and knows nothing about excavation: its vocabulary is
//! tensors, layers and optimisers.
//!
//! **Entry points:** none yet. The tensor, layer and model API arrives with the excavo-nn issue
//! ("the neural-network core"); until then the crate exports nothing, by design.
