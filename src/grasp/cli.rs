#[derive(clap::Args)]
pub struct GraspCloudArgs {}
pub fn run_grasp_cloud(_a: Option<&str>, _b: &GraspCloudArgs) -> crate::Result<()> {
    Err(crate::Error::input("WIP"))
}
