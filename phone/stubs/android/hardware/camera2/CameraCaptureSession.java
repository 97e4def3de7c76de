// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware.camera2;
public abstract class CameraCaptureSession implements AutoCloseable {
    public abstract int setRepeatingRequest(CaptureRequest request, CaptureCallback listener, android.os.Handler handler) throws CameraAccessException;
    public abstract void close();
    public abstract static class StateCallback {
        public abstract void onConfigured(CameraCaptureSession session);
        public abstract void onConfigureFailed(CameraCaptureSession session);
    }
    public abstract static class CaptureCallback {
        public void onCaptureCompleted(CameraCaptureSession session, CaptureRequest request, TotalCaptureResult result) { throw new RuntimeException("Stub!"); }
    }
}
