fn main() {
    for a in brickvol_gpu::list_adapters(&Default::default()) {
        println!("{}", a.describe());
    }
}
