fn main() {
    println!("alfe");
}
