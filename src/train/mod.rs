pub mod checkpoint_file;
pub mod plot;
