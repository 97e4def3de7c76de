// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware.camera2;
public final class CameraManager {
    private CameraManager() { throw new RuntimeException("Stub!"); }
    public String[] getCameraIdList() throws CameraAccessException { throw new RuntimeException("Stub!"); }
    public CameraCharacteristics getCameraCharacteristics(String id) throws CameraAccessException { throw new RuntimeException("Stub!"); }
    public void openCamera(String id, CameraDevice.StateCallback cb, android.os.Handler h) throws CameraAccessException { throw new RuntimeException("Stub!"); }
}
