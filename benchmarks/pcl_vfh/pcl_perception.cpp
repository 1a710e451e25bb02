// PCL doing the costly work of keyframe_lfd.perception on one frame, timed stage by stage: the
// peer of benchmarks/bench_perception.py. Built as a shared library (harness.build_library) and
// called in the benchmark's own process through ctypes, alternately with the Python pipeline.
//
// extern "C" int pcl_perception(...): see the comment on the function. The three stages, each
// with keyframe_lfd's parameters and PCL's own algorithms:
//
//   plane    RANSAC table plane: SampleConsensusModelPerpendicularPlane (axis +z, 30 deg),
//            RandomSampleConsensus with a 5 mm threshold and at most `plane_iterations`
//            hypotheses, stopping early once a plane is found with `probability` (PCL's
//            default 0.99; 1 draws all of them, as keyframe_lfd draws its 128), then the
//            least-squares refinement on the inliers (optimizeModelCoefficients), as
//            SACSegmentation::setOptimizeCoefficients does;
//   normals  IntegralImageNormalEstimation (COVARIANCE_MATRIX, a (2r+1)^2 pixel window, normals
//            flipped towards the viewpoint) over the segment's organised crop (NaN outside it):
//            PCL's image-window normals, the counterpart of keyframe_lfd's box-filter PCA;
//   vfh      VFHEstimation (308 bins) on the segment's points with finite PCL normals.
//
// Times are steady_clock seconds of each stage (building the stage's objects included; copying
// the caller's arrays into PCL clouds is done before and not timed).

#include <pcl/features/integral_image_normal.h>
#include <pcl/features/vfh.h>
#include <pcl/point_types.h>
#include <pcl/sample_consensus/ransac.h>
#include <pcl/sample_consensus/sac_model_perpendicular_plane.h>
#include <pcl/search/kdtree.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <limits>

namespace {

using Clock = std::chrono::steady_clock;

// RANSAC with its iteration count readable (PCL 1.13 keeps it protected)
struct Ransac : pcl::RandomSampleConsensus<pcl::PointXYZ> {
  using pcl::RandomSampleConsensus<pcl::PointXYZ>::RandomSampleConsensus;
  int iterations() const { return iterations_; }
};

double seconds(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double>(b - a).count();
}

}  // namespace

// table: (n_table, 3) robot-frame points of the pixel grid the Python pipeline fits its plane to.
// crop: (crop_h, crop_w, 3) the segment's organised crop, NaN outside the segment.
// viewpoint: (3,) camera centre. radius: half window of the normals (2 -> 5x5).
// plane_iterations, probability: RANSAC's most hypotheses and its confidence to stop early.
// Outputs: times[3] (plane, normals, vfh seconds), plane[4] (a, b, c, d: the refined plane),
// normals (crop_h * crop_w * 3, NaN where none), vfh308[308], iterations[1] (RANSAC's).
// Returns 0, or a negative number naming the stage that failed (-1 plane, -2 vfh).
extern "C" int pcl_perception(const double* table, std::int64_t n_table, const double* crop,
                              std::int64_t crop_h, std::int64_t crop_w, const double* viewpoint,
                              int radius, int plane_iterations, double probability,
                              double* times, double* plane,
                              double* normals, double* vfh308, double* iterations) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->resize(n_table);
  for (std::int64_t i = 0; i < n_table; ++i)
    (*cloud)[i] = pcl::PointXYZ(static_cast<float>(table[3 * i]),
                                static_cast<float>(table[3 * i + 1]),
                                static_cast<float>(table[3 * i + 2]));
  pcl::PointCloud<pcl::PointXYZ>::Ptr organised(new pcl::PointCloud<pcl::PointXYZ>);
  organised->width = static_cast<std::uint32_t>(crop_w);
  organised->height = static_cast<std::uint32_t>(crop_h);
  organised->is_dense = false;
  organised->resize(crop_h * crop_w);
  for (std::int64_t i = 0; i < crop_h * crop_w; ++i)
    (*organised)[i] = pcl::PointXYZ(static_cast<float>(crop[3 * i]),
                                    static_cast<float>(crop[3 * i + 1]),
                                    static_cast<float>(crop[3 * i + 2]));
  const float vx = static_cast<float>(viewpoint[0]);
  const float vy = static_cast<float>(viewpoint[1]);
  const float vz = static_cast<float>(viewpoint[2]);

  // ---- plane
  auto t0 = Clock::now();
  pcl::SampleConsensusModelPerpendicularPlane<pcl::PointXYZ>::Ptr model(
      new pcl::SampleConsensusModelPerpendicularPlane<pcl::PointXYZ>(cloud));
  model->setAxis(Eigen::Vector3f(0.0f, 0.0f, 1.0f));
  model->setEpsAngle(30.0 * M_PI / 180.0);
  Ransac ransac(model, 0.005);
  ransac.setMaxIterations(plane_iterations);
  ransac.setProbability(probability);
  if (!ransac.computeModel()) return -1;
  pcl::Indices inliers;
  ransac.getInliers(inliers);
  Eigen::VectorXf coarse, refined;
  ransac.getModelCoefficients(coarse);
  model->optimizeModelCoefficients(inliers, coarse, refined);
  auto t1 = Clock::now();
  iterations[0] = ransac.iterations();
  for (int k = 0; k < 4; ++k) plane[k] = refined[k];

  // ---- normals
  pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setNormalEstimationMethod(ne.COVARIANCE_MATRIX);
  ne.setRectSize(2 * radius + 1, 2 * radius + 1);
  ne.setDepthDependentSmoothing(false);
  ne.setViewPoint(vx, vy, vz);
  ne.setInputCloud(organised);
  pcl::PointCloud<pcl::Normal> estimated;
  ne.compute(estimated);
  auto t2 = Clock::now();

  // ---- VFH of the segment's points with a finite normal
  pcl::PointCloud<pcl::PointXYZ>::Ptr points(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::PointCloud<pcl::Normal>::Ptr point_normals(new pcl::PointCloud<pcl::Normal>);
  for (std::size_t i = 0; i < estimated.size(); ++i) {
    const auto& p = (*organised)[i];
    const auto& n = estimated[i];
    if (!std::isfinite(p.x) || !std::isfinite(n.normal_x) || !std::isfinite(n.normal_y) ||
        !std::isfinite(n.normal_z))
      continue;
    points->push_back(p);
    point_normals->push_back(n);
  }
  if (points->size() < 2) return -2;
  pcl::VFHEstimation<pcl::PointXYZ, pcl::Normal, pcl::VFHSignature308> vfh;
  pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
  vfh.setInputCloud(points);
  vfh.setInputNormals(point_normals);
  vfh.setSearchMethod(tree);
  vfh.setViewPoint(vx, vy, vz);
  pcl::PointCloud<pcl::VFHSignature308> signature;
  vfh.compute(signature);
  auto t3 = Clock::now();
  if (signature.size() != 1) return -2;

  times[0] = seconds(t0, t1);
  times[1] = seconds(t1, t2);
  times[2] = seconds(t2, t3);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (std::size_t i = 0; i < estimated.size(); ++i) {
    const auto& n = estimated[i];
    const bool ok = std::isfinite(n.normal_x) && std::isfinite((*organised)[i].x);
    normals[3 * i] = ok ? n.normal_x : nan;
    normals[3 * i + 1] = ok ? n.normal_y : nan;
    normals[3 * i + 2] = ok ? n.normal_z : nan;
  }
  for (int k = 0; k < 308; ++k) vfh308[k] = signature[0].histogram[k];
  return 0;
}
