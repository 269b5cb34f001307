use io_can::*;
#[test]
fn default_dbc_builds_a_bridge() {
    let db = Database::parse(DEFAULT_DBC).unwrap();
    let b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    println!("{:#?}", b.bus_load());
}
