// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.net;
public class LocalServerSocket implements java.io.Closeable {
    public LocalServerSocket(String name) throws java.io.IOException { throw new RuntimeException("Stub!"); }
    public LocalSocket accept() throws java.io.IOException { throw new RuntimeException("Stub!"); }
    public void close() throws java.io.IOException { throw new RuntimeException("Stub!"); }
}
