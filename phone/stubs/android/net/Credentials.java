// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.net;
public class Credentials {
    public Credentials(int pid, int uid, int gid) { throw new RuntimeException("Stub!"); }
    public int getPid() { throw new RuntimeException("Stub!"); }
    public int getUid() { throw new RuntimeException("Stub!"); }
    public int getGid() { throw new RuntimeException("Stub!"); }
}
