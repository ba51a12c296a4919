/* dmloc's topic payloads for C and C++ clients of iceoryx2.
 *
 * The same layouts as the Rust crate dmloc-msgs (#[repr(C)]), field for field; a test of
 * that crate compiles this header and checks every size and offset against Rust's. Each
 * struct's iceoryx2 type name is given beside it (DMLOC_TYPE_NAME_*): a client declares
 * its ports with that name, the size and the alignment, as the Rust processes do.
 * Services are named "{prefix}/{topic}" (prefix "dmloc" unless DMLOC_PREFIX says
 * otherwise); topics: frames, odometry, ground_truth, likelihood, pose, belief, health,
 * control. Text fields are UTF-8, NUL-padded. */
#ifndef DMLOC_MSGS_H
#define DMLOC_MSGS_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DMLOC_LAYOUT_VERSION 5u
#define DMLOC_ANY_FLOOR 0xFFFFFFFFu
#define DMLOC_MAX_MODES 4
#define DMLOC_SERVICE_NAME_BYTES 32
#define DMLOC_LAST_ERROR_BYTES 128
#define DMLOC_MAX_SERVICES 8
#define DMLOC_CONTROL_MESSAGE_BYTES 128

/* PoseEstimate.status, ControlResponse.status */
enum { DMLOC_POSE_UNKNOWN = 0, DMLOC_POSE_OK = 1, DMLOC_POSE_AMBIGUOUS = 2, DMLOC_POSE_LOST = 3 };
/* ServiceHealth.state */
enum {
    DMLOC_SERVICE_UNKNOWN = 0, DMLOC_SERVICE_STARTING = 1, DMLOC_SERVICE_RUNNING = 2,
    DMLOC_SERVICE_RESTARTING = 3, DMLOC_SERVICE_FAILED = 4, DMLOC_SERVICE_STOPPED = 5
};
/* ControlRequest.kind */
enum { DMLOC_CONTROL_SET_POSE = 1, DMLOC_CONTROL_RELOCALISE = 2, DMLOC_CONTROL_STATUS = 3 };
/* FrameHeader.pixel_format */
enum { DMLOC_PIXEL_RGB8 = 1, DMLOC_PIXEL_GRAY8 = 2 };
/* Odometry.flags */
enum { DMLOC_ODOMETRY_LINEAR_VELOCITY_VALID = 1, DMLOC_ODOMETRY_ANGULAR_VELOCITY_VALID = 2 };

#define DMLOC_TYPE_NAME_HEADER "DmlocHeader"
typedef struct DmlocHeader {
    uint32_t layout_version;
    uint32_t _pad;
    uint64_t seq;
    uint64_t stamp_ns;
    uint64_t source_seq;
    uint64_t source_stamp_ns;
} DmlocHeader;

#define DMLOC_TYPE_NAME_POSE2 "DmlocPose2"
typedef struct DmlocPose2 {
    double x_m;
    double y_m;
    double yaw_rad;
} DmlocPose2;

#define DMLOC_TYPE_NAME_MODE "DmlocMode"
typedef struct DmlocMode {
    double x_m;
    double y_m;
    double yaw_rad;
    double mass;
    uint32_t floor;   /* the mode's floor, 0 = the lowest */
    uint32_t _pad;
} DmlocMode;

/* User header of `likelihood` (payload: plane_count planes of width × height float,
   row-major, y up, back to back: one per floor, or one for every floor). */
#define DMLOC_TYPE_NAME_LIKELIHOOD_HEADER "DmlocLikelihoodHeader"
typedef struct DmlocLikelihoodHeader {
    DmlocHeader header;
    uint32_t width;
    uint32_t height;
    double origin_x_m;
    double origin_y_m;
    double cell_m;
    uint64_t frames_dropped;
    uint64_t frames_rejected;
    uint32_t plane_count;   /* planes in the payload, ≥ 1 */
    uint32_t _pad;
} DmlocLikelihoodHeader;

/* User header of `belief` (payload: width × height float, the xy marginal). */
#define DMLOC_TYPE_NAME_BELIEF_HEADER "DmlocBeliefHeader"
typedef struct DmlocBeliefHeader {
    DmlocHeader header;
    uint32_t width;
    uint32_t height;
    double origin_x_m;
    double origin_y_m;
    double cell_m;
} DmlocBeliefHeader;

/* Payload of `pose`. covariance: row-major 3 × 3 over (x, y, yaw). */
#define DMLOC_TYPE_NAME_POSE_ESTIMATE "DmlocPoseEstimate"
typedef struct DmlocPoseEstimate {
    DmlocHeader header;
    DmlocPose2 pose_in_map;
    double covariance[9];
    uint32_t status;
    uint32_t mode_count;
    double entropy_nats;
    DmlocMode modes[DMLOC_MAX_MODES];
    DmlocPose2 map_to_odom;
    uint64_t odom_age_ns;
    uint64_t inputs_dropped;
    uint64_t inputs_rejected;
    uint32_t floor;             /* the pose's floor, 0 = the lowest */
    uint32_t floor_count;       /* floors the belief spans */
    double floor_probability;   /* probability of `floor` */
} DmlocPoseEstimate;

/* User header of `frames` (payload: camera_count images of one size back to back, in rig
   order, each height rows stride_bytes apart: one time step's frame set). */
#define DMLOC_TYPE_NAME_FRAME_HEADER "DmlocFrameHeader"
typedef struct DmlocFrameHeader {
    DmlocHeader header;
    uint32_t width;
    uint32_t height;
    uint32_t stride_bytes;
    uint32_t pixel_format;
    uint32_t camera_id;      /* the first camera of the set */
    uint32_t camera_count;   /* images in the payload, 1 ..= 8 */
} DmlocFrameHeader;

#define DMLOC_TYPE_NAME_ODOMETRY "DmlocOdometry"
typedef struct DmlocOdometry {
    DmlocHeader header;
    DmlocPose2 pose_in_odom;
    double linear_velocity_mps;
    double angular_velocity_radps;
    uint32_t flags;
    uint32_t _pad;
} DmlocOdometry;

#define DMLOC_TYPE_NAME_GROUND_TRUTH "DmlocGroundTruth"
typedef struct DmlocGroundTruth {
    DmlocHeader header;
    DmlocPose2 pose_in_map;
} DmlocGroundTruth;

#define DMLOC_TYPE_NAME_SERVICE_HEALTH "DmlocServiceHealth"
typedef struct DmlocServiceHealth {
    uint8_t name[DMLOC_SERVICE_NAME_BYTES];
    uint32_t state;
    uint32_t restarts;
    uint64_t drops;
    uint64_t rejected;
    uint8_t last_error[DMLOC_LAST_ERROR_BYTES];
    uint32_t pid;
    uint32_t _pad;
} DmlocServiceHealth;

/* Payload of `health`. */
#define DMLOC_TYPE_NAME_HEALTH "DmlocHealth"
typedef struct DmlocHealth {
    DmlocHeader header;
    uint32_t count;
    uint32_t _pad;
    DmlocServiceHealth services[DMLOC_MAX_SERVICES];
} DmlocHealth;

/* Request of `control` (request-response). */
#define DMLOC_TYPE_NAME_CONTROL_REQUEST "DmlocControlRequest"
typedef struct DmlocControlRequest {
    DmlocHeader header;
    uint32_t kind;
    uint32_t floor;   /* set pose: the floor, or DMLOC_ANY_FLOOR (not known) */
    DmlocPose2 pose_in_map;
    double covariance[9];
} DmlocControlRequest;

/* Response of `control`. */
#define DMLOC_TYPE_NAME_CONTROL_RESPONSE "DmlocControlResponse"
typedef struct DmlocControlResponse {
    DmlocHeader header;
    uint32_t ok;
    uint32_t status;
    DmlocPose2 pose_in_map;
    double covariance[9];
    double entropy_nats;
    uint8_t message[DMLOC_CONTROL_MESSAGE_BYTES];
} DmlocControlResponse;

#ifdef __cplusplus
}
#endif

#endif /* DMLOC_MSGS_H */
