// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware.camera2;
public final class CameraCharacteristics extends CameraMetadata<CameraCharacteristics.Key<?>> {
    public static final class Key<T> {
        private Key() { throw new RuntimeException("Stub!"); }
    }
    public static final Key<Integer> LENS_FACING = null;
    public static final Key<int[]> REQUEST_AVAILABLE_CAPABILITIES = null;
    public static final Key<android.util.Range<Long>> SENSOR_INFO_EXPOSURE_TIME_RANGE = null;
    public static final Key<android.util.Range<Integer>> SENSOR_INFO_SENSITIVITY_RANGE = null;
    public static final Key<Long> SENSOR_INFO_MAX_FRAME_DURATION = null;
    public static final Key<Byte> REQUEST_PIPELINE_MAX_DEPTH = null;
    public <T> T get(Key<T> key) { throw new RuntimeException("Stub!"); }
}
