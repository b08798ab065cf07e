//! Importers of recordings made elsewhere (the authors' .npz folders).
