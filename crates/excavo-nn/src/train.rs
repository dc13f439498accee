//! Training loop helper: minibatches shuffled from a seed, step decay, early stopping, and
//! checkpoint/resume (placeholder filled below).
